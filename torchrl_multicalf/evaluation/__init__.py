"""Evaluating policies as the published control-task protocol does: one env per trial, seeded, float32 returns."""

from torchrl_multicalf.evaluation.published_trials import TrialOutcome, run_published_trials

__all__ = ["TrialOutcome", "run_published_trials"]
