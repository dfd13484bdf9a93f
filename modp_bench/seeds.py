"""Seed ranges. Demonstration and evaluation seeds are disjoint by construction, so no evaluation
episode was ever demonstrated (docs/architecture.md, "Seeds")."""

from __future__ import annotations

DEMO_SEED_START = 0
DEMO_SEED_END = 999_999  # inclusive; collection retries further seeds inside this range
EVAL_SEED_START = 1_000_000
#: Selection episodes: where design choices judged by success are made (docs/interface.md); disjoint from the
#: demonstrations and from the evaluation episodes, which only report.
SELECTION_SEED_START = 2_000_000
SEED_SETS = ("evaluation", "selection")
MW_DEMO_SEED_START = 0
MW_EVAL_SEED_START = 1_000_000
#: Selection episodes: where design choices judged by success are made (docs/interface.md); disjoint from the
#: demonstrations and from the evaluation episodes, which only report.
SELECTION_SEED_START = 2_000_000
SEED_SETS = ("evaluation", "selection")
# training seeds of the runs `modp-bench sweep` launches by default (and the report expects for hpt/modp)
DEFAULT_RUN_SEEDS = (0, 1, 2)


def demo_seeds(n: int, start: int = DEMO_SEED_START) -> range:
    if start + n - 1 > DEMO_SEED_END:
        raise ValueError("demonstration seed range exhausted")
    return range(start, start + n)


def eval_seeds(n: int, seed_set: str = "evaluation") -> range:
    """Evaluation episode i of every cell uses seed EVAL_SEED_START + i (same seeds for every method); with
    ``seed_set="selection"``, SELECTION_SEED_START + i."""
    if seed_set not in SEED_SETS:
        raise ValueError(f"unknown seed set {seed_set!r} (known: {', '.join(SEED_SETS)})")
    start = SELECTION_SEED_START if seed_set == "selection" else EVAL_SEED_START
    if n > SELECTION_SEED_START - EVAL_SEED_START:
        raise ValueError("too many episodes for one seed set")
    return range(start, start + n)


def is_eval_seed(seed: int) -> bool:
    return seed >= EVAL_SEED_START
