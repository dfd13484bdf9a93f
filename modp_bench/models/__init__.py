"""Policies: HPT (baseline) and MoDP (AEPD + PPD + DPR)."""
