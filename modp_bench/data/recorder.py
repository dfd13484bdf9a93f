"""The recorder of ``modp-bench collect``: ManiSkill's ``RecordEpisode`` with a cheaper ``step`` (same files).

The env state is read straight from SAPIEN (:class:`_StateReader`) instead of through ``get_state_dict()``'s
batched torch structures, checked against it after every reset and once in motion per env; steps are buffered
in lists and concatenated once per episode; the imports are exempted from garbage collection while a chunk runs
(:func:`modp_bench.runtime.objects_frozen_for_gc`).
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np


class _StateReader:
    """``env.get_state_dict()`` of a one-sub-scene physx_cpu env read straight from the SAPIEN objects, as the
    ``[1, 1, D]`` float32 arrays ``RecordEpisode`` buffers (``to_numpy(batch(state_dict))``).

    ManiSkill builds a batched ``Pose`` and a few torch tensors per actor and articulation (~0.6 ms a step on
    PushCube, a tenth of ``env.step``); the values are the same float32 copies of PhysX's state in the same
    order: per non-static actor ``[p, q, linear velocity, angular velocity]`` (zeros unless dynamic), per
    articulation ``[root p, root q, root velocities, qpos, qvel]`` (mani-skill 3.0.1, ``Actor.get_state`` and
    ``Articulation.get_state``). :meth:`matches` checks it against the env's own ``get_state_dict``.
    """

    def __init__(self, base: Any) -> None:
        scene = base.scene
        self.readers: dict[str, dict[str, Callable[[], np.ndarray]]] = {"actors": {}, "articulations": {}}
        for actor in scene.state_dict_registry.actors.values():
            if actor.px_body_type == "static":
                continue
            (obj,) = actor._objs
            body = actor._bodies[0] if actor.px_body_type == "dynamic" else None
            self.readers["actors"][actor.name] = self._actor(obj, body)
        for art in scene.state_dict_registry.articulations.values():
            (obj,) = art._objs
            (link,) = art.root._objs
            self.readers["articulations"][art.name] = self._articulation(obj, link)
        self.readers = {k: v for k, v in self.readers.items() if v}

    @staticmethod
    def _actor(obj: Any, body: Any) -> Callable[[], np.ndarray]:
        def read() -> np.ndarray:
            out = np.zeros((1, 1, 13), np.float32)
            row = out[0, 0]
            pose = obj.pose
            row[0:3], row[3:7] = pose.p, pose.q
            if body is not None:
                row[7:10], row[10:13] = body.linear_velocity, body.angular_velocity
            return out

        return read

    @staticmethod
    def _articulation(obj: Any, link: Any) -> Callable[[], np.ndarray]:
        dof = int(obj.dof)

        def read() -> np.ndarray:
            out = np.empty((1, 1, 13 + 2 * dof), np.float32)
            row = out[0, 0]
            pose = link.entity_pose
            row[0:3], row[3:7] = pose.p, pose.q
            row[7:10], row[10:13] = link.linear_velocity, link.angular_velocity
            row[13 : 13 + dof], row[13 + dof :] = obj.qpos, obj.qvel
            return out

        return read

    def __call__(self) -> dict[str, dict[str, np.ndarray]]:
        return {kind: {name: read() for name, read in group.items()} for kind, group in self.readers.items()}

    def matches(self, reference: dict) -> bool:
        """Same keys in the same order, shapes, dtypes and bytes as ``reference`` (``to_numpy(batch(...))`` of
        the env's ``get_state_dict()``)."""
        mine = self()
        if list(mine) != list(reference):
            return False
        for kind, group in mine.items():
            if list(group) != list(reference[kind]):
                return False
            for name, a in group.items():
                b = reference[kind][name]
                if not isinstance(b, np.ndarray) or a.dtype != b.dtype or a.shape != b.shape:
                    return False
                if a.tobytes() != b.tobytes():
                    return False
        return True


#: ``RecordEpisode``'s per-step buffer fields (``mani_skill.utils.wrappers.record.Step``), in its append order.
_STEP_FIELDS = ("state", "observation", "action", "reward", "terminated", "truncated", "done", "success", "fail")


def _snapshot(x: Any) -> Any:
    """``common.to_numpy(common.batch(x))`` as an owned copy (a leading axis of 1 on every leaf): what
    ``RecordEpisode.step`` appends, kept until the episode's buffer is assembled."""
    import torch

    if isinstance(x, dict):
        return {k: _snapshot(v) for k, v in x.items()}
    if isinstance(x, torch.Tensor):
        return x.cpu().numpy()[None, :].copy()  # indexing the numpy view: a tenth of torch's cost
    if isinstance(x, np.ndarray):
        return (x.reshape(1, 1) if x.shape == () else x[None, :]).copy()
    from mani_skill.utils import common

    return common.to_numpy(common.batch(x))


def _append_all(x: Any, ys: list[Any]) -> Any:
    """``x`` after ``x = common.append_dict_array(x, y)`` for each ``y`` in ``ys`` (mani-skill 3.0.1), with one
    concatenation per leaf instead of one per step: the same arrays, dtypes and key order."""
    if x is None or any(y is None for y in ys):
        return None  # RecordEpisode drops success / fail for good once a step's info lacks them
    if isinstance(x, dict):
        for k in x:
            x[k] = _append_all(x[k], [y[k] for y in ys])
        return x
    if not isinstance(x, np.ndarray):
        from mani_skill.utils import common

        for y in ys:
            x = common.append_dict_array(x, y)
        return x
    parts, rows = [x], x.shape[0]
    for y in ys:
        if x.ndim > y.ndim:  # append_dict_array's fix-up for a step without the env axis
            if x.shape[1] == 1:
                y = y[:, None, :]
            elif rows == 1:
                y = y[None, ...]
        parts.append(y)
        rows += y.shape[0]
    return np.concatenate(parts)


@functools.cache
def _recorder_class() -> type:
    """ManiSkill's ``RecordEpisode`` with a cheaper ``step`` for ``modp-bench collect`` (same files).

    ``step`` is mani-skill 3.0.1's trajectory branch (no video) with the env state from :class:`_StateReader`
    instead of ``get_state_dict()``. Where the reader may differ from the env's own state dict (an env that
    overrides ``get_state_dict``, a controller with state, more than one sub-scene, GPU simulation) it is not
    used; where it is, it is checked against ``get_state_dict()`` after every reset (the state RecordEpisode
    buffers there) and at the last step of the env's first episode, before it is written (a state in motion);
    a mismatch raises instead of writing the episode.
    """
    from mani_skill.envs.sapien_env import BaseEnv
    from mani_skill.utils import common
    from mani_skill.utils.wrappers.record import RecordEpisode

    class CollectRecordEpisode(RecordEpisode):
        def __init__(self, env: Any, **kwargs: Any) -> None:
            super().__init__(env, **kwargs)
            if self._save_video or self.render_substeps:
                raise ValueError("CollectRecordEpisode records trajectories only (save_video=False)")
            self._reader: _StateReader | None = None
            self._pending: list[dict[str, Any]] = []
            self._checked_moving = False

        def _usable(self) -> bool:
            base = self.base_env
            return (
                type(base).get_state_dict is BaseEnv.get_state_dict
                and base.num_envs == 1
                and not base.gpu_sim_enabled
                and len(base.agent.get_controller_state()) == 0
            )

        def _check(self, where: str, reference: dict | None = None) -> None:
            if self._reader is None or not self.record_env_state:
                return
            if reference is None:
                reference = common.to_numpy(common.batch(self.base_env.get_state_dict()))
            if not self._reader.matches(reference):
                raise RuntimeError(f"collect's env-state reader disagrees with env.get_state_dict() {where}")

        def _materialize(self) -> None:
            """Append the steps buffered since the last call to RecordEpisode's trajectory buffer."""
            if not self._pending:
                return
            steps, self._pending = self._pending, []
            buf = self._trajectory_buffer
            for name in _STEP_FIELDS:
                if name == "reward" and not self.record_reward:
                    continue
                setattr(buf, name, _append_all(getattr(buf, name), [st[name] for st in steps]))

        def reset(self, *args: Any, **kwargs: Any) -> Any:
            self._materialize()
            out = super().reset(*args, **kwargs)
            if self.save_trajectory and self.record_env_state:
                if out[1].get("reconfigure", False) or self._reader is None:
                    self._reader = _StateReader(self.base_env) if self._usable() else None
                # RecordEpisode.reset has just buffered get_state_dict() as the episode's first state
                first = {k: {n: a[-1:] for n, a in g.items()} for k, g in self._trajectory_buffer.state.items()}
                self._check("after env.reset", first)
            return out

        def flush_trajectory(self, *args: Any, **kwargs: Any) -> None:
            self._materialize()
            if not self._checked_moving:  # once per env: a state in motion (a reset's has zero velocities)
                self._check("at the last step of its first episode")
                self._checked_moving = self._reader is not None
            super().flush_trajectory(*args, **kwargs)

        def close(self) -> None:
            self._materialize()
            super().close()

        def step(self, action: Any) -> Any:
            if self._reader is None or not self.save_trajectory or not self.record_env_state:
                self._materialize()
                return super().step(action)
            obs, rew, terminated, truncated, info = self.env.step(action)
            self._pending.append(
                {
                    "state": self._reader(),
                    "observation": _snapshot(obs),
                    "action": _snapshot(action),
                    "reward": _snapshot(rew),
                    "terminated": _snapshot(terminated),
                    "truncated": _snapshot(truncated),
                    "done": _snapshot(terminated | truncated),
                    "success": _snapshot(info["success"]) if "success" in info else None,
                    "fail": _snapshot(info["fail"]) if "fail" in info else None,
                }
            )
            self._elapsed_record_steps += 1
            return obs, rew, terminated, truncated, info

    return CollectRecordEpisode


# ---- one cell ------------------------------------------------------------------------------------------------


@contextmanager
def _json_written_at_close() -> Iterator[None]:
    """RecordEpisode rewrites its whole JSON after every saved episode (quadratic in the episodes, ~15 ms each
    by the end of a chunk); a chunk's files only count once renamed after ``close()``, which writes the JSON
    itself, so the per-episode rewrites are skipped while the chunk runs (mani-skill 3.0.1's module global)."""
    record_module = importlib.import_module("mani_skill.utils.wrappers.record")

    real = record_module.dump_json
    record_module.dump_json = lambda *args, **kwargs: None
    try:
        yield
    finally:
        record_module.dump_json = real
