"""Evaluating policies: rollouts and their first-episode statistics, the published trials, the paired comparison and its
verdict, the statistics, the episode cache, the reports and the aggregation of a sweep."""

from torchrl_multicalf.evaluation.published_trials import TrialOutcome, run_trials

__all__ = ["TrialOutcome", "run_trials"]
