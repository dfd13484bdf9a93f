# Selection only: the paired control of modp-ft5000 (pi_base continued with the HPT loss for as many steps;
# baselines/hpt-equal-steps.yaml). Not a leaderboard method.
method: hpt-equal-ft5000
extends: hpt-equal-steps
description: HPT continued from pi_base for modp-ft5000's fine-tuning steps (selection)
steps_of: modp-ft5000
