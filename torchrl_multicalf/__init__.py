"""Multi-CALF for TorchRL: combine a reward-seeking base policy with a goal-reaching alternative."""

__version__ = "0.1.0"
