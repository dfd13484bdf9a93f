# Selection only: the paired control of modp-ft2500 (pi_base continued with the HPT loss for as many steps;
# baselines/hpt-equal-steps.yaml). Not a leaderboard method.
method: hpt-equal-ft2500
extends: hpt-equal-steps
description: HPT continued from pi_base for modp-ft2500's fine-tuning steps (selection)
steps_of: modp-ft2500
