"""Scripted experts with privileged state, one per env family (drawer / push_cube / place_sphere).

Each :class:`~modp_bench.experts.core.Expert` has ``reset(env, seed)`` and ``act(env, obs) -> np.ndarray``
(the raw action of the grid's control mode) and runs closed loop on ``env.unwrapped``'s state. They drive the
*same* task a policy sees: the env from :func:`modp_bench.grid.make.make_cell_env` (control mode, episode
limit, ``info["success"]``). See docs/experts.md.
"""

from __future__ import annotations

from ..errors import BenchError
from ..grid.config import Grid, cell_key
from ..policies import PolicySpec, register_spec
from .core import EpisodeResult, Expert, run_episode
from .drawer import DrawerExpert
from .tabletop import PlaceSphereExpert, PushCubeExpert

#: Expert class per env family.
EXPERTS: dict[str, type[Expert]] = {
    "drawer": DrawerExpert,
    "push_cube": PushCubeExpert,
    "place_sphere": PlaceSphereExpert,
}

#: Env family per ManiSkill env id (the grid's envs, and the stock tabletop tasks they extend).
ENV_FAMILIES: dict[str, str] = {
    "ModpDrawer-v1": "drawer",
    "ModpPushCube-v1": "push_cube",
    "PushCube-v1": "push_cube",
    "ModpPlaceSphere-v1": "place_sphere",
    "PlaceSphere-v1": "place_sphere",
}


def expert_family(env_id: str) -> str:
    """The expert family of a ManiSkill env id; ``KeyError`` for an env without an expert."""
    return ENV_FAMILIES[env_id]


def make_expert(env_id: str) -> Expert:
    """A fresh expert for ``env_id`` (call ``reset(env, seed)`` after each ``env.reset``)."""
    return EXPERTS[expert_family(env_id)]()


def expert_for(grid: Grid, agent: str, env: str) -> Expert:
    """The expert of grid cell ``(agent, env)``; a BenchError naming the grid field if there is none."""
    grid.check_agent(agent)
    spec = grid.check_env(env)
    if spec.env_id not in ENV_FAMILIES:
        raise BenchError(
            f"no scripted expert for {spec.env_id!r} (cell {cell_key(agent, env)}; known: {', '.join(ENV_FAMILIES)})",
            grid.source,
            f"envs.{env}.env_id",
        )
    return make_expert(spec.env_id)


def expert_actor_factory(grid: Grid):
    """Actors of the ``expert`` policy for the grid's evaluation: the scripted expert of each cell."""

    def make(agent: str, env: str) -> Expert:
        return expert_for(grid, agent, env)

    return make


#: The scripted experts as a policy a method file names (``policy: expert``): nothing is trained.
register_spec(PolicySpec("expert", None, trains=False, make_actor=expert_actor_factory, suites=("grid",)), __name__)

__all__ = [
    "ENV_FAMILIES",
    "EXPERTS",
    "EpisodeResult",
    "Expert",
    "expert_actor_factory",
    "expert_family",
    "expert_for",
    "make_expert",
    "run_episode",
]
