"""The 21 MetaWorld tasks of the paper's Table 1, the paper's published numbers, and the other 29 MT50 tasks
(:data:`PRETRAIN`), on which this project pretrains the trunk of the finetune columns (docs/metaworld.md).

The paper (Table 1, "Per-task success rate on 20 MetaWorld tasks"; the table has 21 rows) names MetaWorld v2 tasks.
MetaWorld 3.1.1 ships only ``-v3`` environments, so each paper name ``X-v2`` maps one-to-one to ``X-v3``
(:data:`PAPER_TO_V3`); the v3 name is what every file, JSON key and ``--tasks`` value uses.
"""

from __future__ import annotations

from ..errors import BenchError

# Table 1 rows in the paper's order (paper spelling).
PAPER_TASKS: tuple[str, ...] = (
    "assembly-v2",
    "basketball-v2",
    "bin-picking-v2",
    "box-close-v2",
    "button-press-topdown-v2",
    "button-press-topdown-wall-v2",
    "button-press-v2",
    "button-press-wall-v2",
    "coffee-button-v2",
    "coffee-pull-v2",
    "coffee-push-v2",
    "dial-turn-v2",
    "disassemble-v2",
    "door-close-v2",
    "door-lock-v2",
    "door-open-v2",
    "door-unlock-v2",
    "drawer-close-v2",
    "drawer-open-v2",
    "faucet-open-v2",
    "hand-insert-v2",
)

PAPER_TO_V3: dict[str, str] = {p: p.removesuffix("-v2") + "-v3" for p in PAPER_TASKS}
V3_TO_PAPER: dict[str, str] = {v: p for p, v in PAPER_TO_V3.items()}
MT21: tuple[str, ...] = tuple(PAPER_TO_V3[p] for p in PAPER_TASKS)
#: MetaWorld's MT50 tasks outside Table 1, in ``metaworld.env_dict.MT50_V3``'s order: the pretraining tasks of the
#: trunk "pretrained here" (never a Table-1 task, so no finetune task was seen in pretraining).
PRETRAIN: tuple[str, ...] = (
    "faucet-close-v3", "hammer-v3", "handle-press-side-v3", "handle-press-v3", "handle-pull-side-v3",
    "handle-pull-v3", "lever-pull-v3", "pick-place-wall-v3", "pick-out-of-hole-v3", "pick-place-v3",
    "plate-slide-v3", "plate-slide-side-v3", "plate-slide-back-v3", "plate-slide-back-side-v3",
    "peg-insert-side-v3", "peg-unplug-side-v3", "soccer-v3", "stick-push-v3", "stick-pull-v3", "push-v3",
    "push-wall-v3", "push-back-v3", "reach-v3", "reach-wall-v3", "shelf-place-v3", "sweep-into-v3", "sweep-v3",
    "window-open-v3", "window-close-v3",
)  # fmt: skip
#: The task sets ``--tasks`` accepts by name.
TASK_SETS: dict[str, tuple[str, ...]] = {"mt21": MT21, "all": MT21, "pretrain": PRETRAIN}

# The paper's Table 1, transcribed exactly: task -> (HPT finetune, HPT scratch, MoDP finetune, MoDP scratch).
PAPER_COLUMNS: tuple[tuple[str, str], ...] = (
    ("hpt", "finetune"),
    ("hpt", "scratch"),
    ("modp", "finetune"),
    ("modp", "scratch"),
)
PAPER_TABLE1: dict[str, tuple[float, float, float, float]] = {
    "assembly-v2": (0.03, 0.40, 0.27, 0.72),
    "basketball-v2": (0.00, 0.63, 0.40, 0.70),
    "bin-picking-v2": (0.27, 0.87, 0.10, 0.83),
    "box-close-v2": (0.10, 0.40, 0.23, 0.53),
    "button-press-topdown-v2": (1.00, 1.00, 1.00, 1.00),
    "button-press-topdown-wall-v2": (1.00, 1.00, 1.00, 1.00),
    "button-press-v2": (0.50, 0.80, 0.83, 1.00),
    "button-press-wall-v2": (1.00, 1.00, 0.97, 1.00),
    "coffee-button-v2": (0.97, 1.00, 0.97, 1.00),
    "coffee-pull-v2": (0.30, 0.47, 0.40, 0.62),
    "coffee-push-v2": (0.50, 0.63, 0.60, 0.87),
    "dial-turn-v2": (0.87, 1.00, 0.57, 0.97),
    "disassemble-v2": (0.03, 0.30, 0.03, 0.30),
    "door-close-v2": (0.23, 1.00, 1.00, 1.00),
    "door-lock-v2": (0.83, 0.97, 0.73, 0.90),
    "door-open-v2": (1.00, 1.00, 1.00, 1.00),
    "door-unlock-v2": (0.80, 1.00, 1.00, 1.00),
    "drawer-close-v2": (0.23, 1.00, 1.00, 1.00),
    "drawer-open-v2": (0.97, 1.00, 1.00, 1.00),
    "faucet-open-v2": (0.43, 1.00, 1.00, 1.00),
    "hand-insert-v2": (0.07, 0.13, 0.10, 0.23),
}
# The "Average" row as printed in the paper (the mean of the rows above is computed separately by the report).
PAPER_AVERAGE: tuple[float, float, float, float] = (0.53, 0.79, 0.68, 0.84)


def paper_value(task_v3: str, method: str, mode: str) -> float | None:
    """The paper's Table-1 success rate for a v3 task name, or None when the paper has no such column."""
    col = (method, mode)
    if col not in PAPER_COLUMNS or task_v3 not in V3_TO_PAPER:
        return None
    return PAPER_TABLE1[V3_TO_PAPER[task_v3]][PAPER_COLUMNS.index(col)]


def parse_tasks(spec: str | None, field: str = "--tasks") -> list[str]:
    """``mt21`` (all 21, Table-1 order), ``pretrain`` (the other 29 MT50 tasks) or a comma list of task names.

    Both spellings are accepted (``door-open-v3`` and the paper's ``door-open-v2``); the result uses v3 names,
    deduplicated, in the order given. An unknown name raises :class:`BenchError` naming ``--tasks``.
    """
    text = (spec or "mt21").strip()
    if text.lower() in TASK_SETS:
        return list(TASK_SETS[text.lower()])
    known = (*MT21, *PRETRAIN)
    out: list[str] = []
    for raw in text.split(","):
        name = raw.strip()
        if not name:
            continue
        v3 = name.removesuffix("-v2").removesuffix("-v3") + "-v3"
        if v3 not in known:
            raise BenchError(
                f"unknown MetaWorld task {name!r}: use mt21, pretrain or MT50 task names (Table 1: {', '.join(MT21)})",
                None,
                field,
            )
        if v3 not in out:
            out.append(v3)
    if not out:
        raise BenchError("no task given: use mt21, pretrain or a comma list of task names", None, field)
    return out


def check_installed(tasks: list[str] | tuple[str, ...] = MT21) -> None:
    """Every task exists in the installed MetaWorld and has a scripted expert in ``metaworld.policies``."""
    import metaworld  # noqa: F401  (registers the Meta-World/* gymnasium ids)
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE
    from metaworld.policies import ENV_POLICY_MAP

    for t in tasks:
        if f"{t}-goal-observable" not in ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE:
            raise BenchError(f"task {t!r} is not in the installed MetaWorld", None, "--tasks")
        if t not in ENV_POLICY_MAP:
            raise BenchError(f"task {t!r} has no scripted policy in metaworld.policies", None, "--tasks")
