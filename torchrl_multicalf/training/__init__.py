"""The training framework of the TD3 and PPO scripts: the loop (resume, Ctrl-C, schedule, checkpoints), the
learners and their update steps on TorchRL's losses, and the helpers (logging, evaluation during training)."""
