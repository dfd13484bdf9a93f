"""Seed ranges. Demonstration and evaluation seeds are disjoint by construction, so no evaluation
episode was ever demonstrated (docs/architecture.md, "Seeds")."""

from __future__ import annotations

DEMO_SEED_START = 0
DEMO_SEED_END = 999_999  # inclusive; collection retries further seeds inside this range
EVAL_SEED_START = 1_000_000
MW_DEMO_SEED_START = 0
MW_EVAL_SEED_START = 1_000_000
# training seeds of the runs `modp-bench sweep` launches by default (and the report expects for hpt/modp)
DEFAULT_RUN_SEEDS = (0, 1, 2)


def demo_seeds(n: int, start: int = DEMO_SEED_START) -> range:
    if start + n - 1 > DEMO_SEED_END:
        raise ValueError("demonstration seed range exhausted")
    return range(start, start + n)


def eval_seeds(n: int) -> range:
    """Evaluation episode i of every cell uses seed EVAL_SEED_START + i (same seeds for every method)."""
    return range(EVAL_SEED_START, EVAL_SEED_START + n)


def is_eval_seed(seed: int) -> bool:
    return seed >= EVAL_SEED_START
