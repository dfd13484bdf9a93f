# Upper bound: HPT trained with the held-out cells added to its training cells, evaluated on the same
# held-out cells. The gap oracle - hpt is what compositional generalization costs (docs/training.md).
method: oracle
extends: hpt
description: HPT trained on train + test cells (upper bound)
train_on_test: true
