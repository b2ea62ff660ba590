"""Constrained training beside the combination: PPO-Lagrangian on Pendulum and the cart-pole, on the same trials as the
control tasks' cells (registration, stage selection, comparison, page). Writes ``docs/results/lagrangian.md``."""
