"""Baseline failure predictors and OOD detectors in the same harness as the method."""
