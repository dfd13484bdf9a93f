"""`modp-bench report`: leaderboards from finished runs (paper Table 2 layout, Table 3 ablation block).

One module per concern: :mod:`.runs` reads and validates run folders, :mod:`.leaderboard` pools them into
blocks, :mod:`.paper` holds the paper's numbers, :mod:`.render` the table / CSV / JSON / chart writers and
:mod:`.grid` the grid leaderboard; the command asks the suite (:meth:`modp_bench.pipeline.Suite.report`), and
MetaWorld's is :func:`modp_bench.metaworld_suite.report.report_metaworld`. Statistics live in
:mod:`modp_bench.stats`; the layout and the rules for mixing runs are in docs/report.md.
"""

from .grid import report_grid
from .leaderboard import HEADROOM_BAND, Block, Leaderboard, MethodResult, build_leaderboard, headroom
from .paper import ABLATIONS, GROUP_ORDER, GROUP_TITLES, PAPER_TABLE2, TABLE3_ROWS
from .runs import RunRecord, discover_runs, load_run

__all__ = [
    "ABLATIONS",
    "GROUP_ORDER",
    "HEADROOM_BAND",
    "GROUP_TITLES",
    "PAPER_TABLE2",
    "TABLE3_ROWS",
    "Block",
    "Leaderboard",
    "MethodResult",
    "RunRecord",
    "build_leaderboard",
    "discover_runs",
    "headroom",
    "load_run",
    "report_grid",
]
