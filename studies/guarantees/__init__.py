"""The guarantees checked on observed runs (Theorems 1-2, Corollary 1): the linear system with bounded noise and
Pendulum (components, checks, report, the Hydra runner ``verify`` and its config ``conf/verify_guarantees.yaml``).
Writes ``docs/results/guarantees/``."""
