"""Demonstrations and training data: the trajectory store (:mod:`.store`), ``modp-bench collect``
(:mod:`.collect`), the balanced chunk dataset (:mod:`.dataset`) and the normalisers (:mod:`.normalize`).

Nothing is imported here, so ``import modp_bench.data.store`` stays free of torch and the simulator.
"""
