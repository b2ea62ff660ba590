"""The held-out test of the control-task recommendation: the CALF line's AUV and robot tasks."""
