"""modp-bench: compositional generalization in cross-embodiment robot learning.

Reproduces the compositional 5x5 setting and the MetaWorld setting of MoDP ("Improving Compositional
Generalization in Cross-Embodiment Learning via Mixture of Disentangled Prototypes", ACM MM 2025).
"""

__version__ = "0.1.0"
