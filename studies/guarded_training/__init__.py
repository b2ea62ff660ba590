"""Guarded training: TD3 trained with the Multi-CALF rule in its collector, against TD3 alone (arms, runner, summary).
Writes ``docs/results/guarded_training.md``."""
