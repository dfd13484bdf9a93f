"""The suites by name: the adapters :func:`modp_bench.pipeline.run` takes (``--suite grid | metaworld``)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .errors import BenchError

if TYPE_CHECKING:
    from .pipeline import Suite

SUITES = ("grid", "metaworld")


def get_suite(name: str) -> Suite:
    """The suite adapter called ``name``: :class:`modp_bench.run.GridSuite` or
    :class:`modp_bench.metaworld_suite.run.MetaWorldSuite`."""
    if name == "grid":
        from .run import GridSuite

        return GridSuite()
    if name == "metaworld":
        from .metaworld_suite.run import MetaWorldSuite

        return MetaWorldSuite()
    raise BenchError(f"unknown suite {name!r} (known: {', '.join(SUITES)})", None, "--suite")
