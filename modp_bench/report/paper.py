"""The paper's numbers, transcribed from Tables 2 and 3 of the MoDP paper in its cell order, and the method
classes of the leaderboard (primary, reference, ablations)."""

from __future__ import annotations

GROUP_ORDER = ("in-domain", "cross-agent", "cross-env", "cross-domain")
GROUP_TITLES = {
    "in-domain": "In-domain",
    "cross-agent": "Cross-Agent-Domain",
    "cross-env": "Cross-Env-Domain",
    "cross-domain": "Cross-Domain",
}

# group -> (held-out cells as printed, alpha_i -> a_i, epsilon_j -> e_j; {method: (per-cell..., Avg.)})
PAPER_TABLE2: dict[str, tuple[tuple[str, ...], dict[str, tuple[float, ...]]]] = {
    "in-domain": (
        ("a2:e1", "a3:e3", "a2:e2", "a3:e1", "a1:e1"),
        {"hpt": (0.40, 0.70, 0.53, 0.51, 0.80, 0.59), "modp": (0.87, 0.80, 0.40, 0.63, 0.93, 0.73)},
    ),
    "cross-agent": (
        ("a5:e3", "a4:e1", "a4:e3", "a5:e1", "a4:e2"),
        {"hpt": (0.63, 0.50, 0.02, 0.13, 0.52, 0.36), "modp": (1.00, 0.63, 0.17, 0.30, 0.67, 0.55)},
    ),
    "cross-env": (
        ("a3:e3", "a2:e3", "a3:e4", "a2:e4", "a1:e5"),
        {"hpt": (0.27, 0.80, 0.18, 0.65, 0.03, 0.39), "modp": (0.53, 0.78, 0.30, 0.67, 0.40, 0.54)},
    ),
    "cross-domain": (
        ("a3:e3", "a3:e5", "a4:e5", "a4:e3", "a5:e4"),
        {"hpt": (0.00, 0.33, 0.19, 0.53, 0.07, 0.22), "modp": (0.20, 0.51, 0.30, 0.67, 0.23, 0.38)},
    ),
}

# Table 3, in the paper's row order: (agent-env prototypes, policy prototypes, L_AEPD) -> Avg. success rate.
ABLATIONS = ("modp-no-aepd-loss", "modp-no-policy-prototypes", "modp-no-agent-env-prototypes")
TABLE3_ROWS: tuple[tuple[str, tuple[bool, bool, bool], float], ...] = (
    ("modp-no-aepd-loss", (True, True, False), 0.58),
    ("modp-no-policy-prototypes", (True, False, True), 0.61),
    ("modp-no-agent-env-prototypes", (False, True, True), 0.65),
    ("modp", (True, True, True), 0.68),
)
PRIMARY_METHODS = ("hpt", "modp")
REFERENCE_METHODS = ("expert", "oracle")
NOT_COMPARABLE = (
    "Reported by the paper, not comparable one to one with the tables above: the paper uses PartNet-Mobility "
    "drawers (ours are procedural), its own demonstrations and a GPU training budget (20k steps, batch 1024)."
)
