"""The studies that reproduce this project's results pages: each folder holds one study's registered constants, runner,
page writer and configs, and imports ``torchrl_multicalf`` as a user would (nothing in the package imports them)."""
