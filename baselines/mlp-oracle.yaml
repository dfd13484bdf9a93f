# The MLP's upper bound: the MLP trained with the held-out cells added to its training cells, evaluated on the
# same held-out cells (as oracle is HPT's). Used by the quickstart, where an HPT oracle would not fit 15 minutes.
method: mlp-oracle
extends: mlp
description: MLP trained on train + test cells (upper bound of the MLP)
train_on_test: true
