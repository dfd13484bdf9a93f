"""The tiny runs whose metrics.json the refactoring guard compares (tests/test_golden.py).

``python tests/golden.py`` collects two demonstrations per training cell of the ``tiny`` sub-grid, runs hpt, mlp
and modp on it with the tiny budget and writes their metrics (without timing and provenance) to
tests/data/golden_metrics.json. Rerun it only when a change is meant to alter what a run computes, and say so in
the commit.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from helpers import MODP_TINY, TINY_TRAIN, collect_tiny, make_tiny, run_args, run_cli, stable  # noqa: E402

GOLDEN = Path(__file__).parent / "data" / "golden_metrics.json"
METHODS = ("hpt", "mlp", "modp")
TINY_EVAL = ["--set", "eval.parallel_envs=2"]


def method_args(methods: str) -> list[str]:
    """``run`` options of the tiny runs of ``methods`` (a comma list)."""
    return [*TINY_TRAIN, *TINY_EVAL, *(MODP_TINY if "modp" in methods.split(",") else [])]


def metrics_of(out: Path, method: str) -> dict:
    path = out / "canonical" / "cross-domain" / method / "seed0" / "metrics.json"
    return stable(json.loads(path.read_text()))


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        tiny = make_tiny(Path(tmp))
        collect_tiny(tiny, "a4:e4,a4:e5,a5:e4")
        golden = {}
        for method in METHODS:
            r = run_cli(*run_args(tiny, method), *method_args(method))
            assert r.returncode == 0, r.stderr[-3000:]
            golden[method] = metrics_of(tiny["out"], method)
    GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")


if __name__ == "__main__":
    main()
