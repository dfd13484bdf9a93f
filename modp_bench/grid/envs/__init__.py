"""Grid environments; importing this package registers ModpDrawer-v1, ModpPushCube-v1, ModpPlaceSphere-v1."""

from . import drawer, tabletop  # noqa: F401

__all__ = ["drawer", "tabletop"]
