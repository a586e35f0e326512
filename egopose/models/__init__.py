"""Learned models on top of the visual features: the state regressor F and its pose integration (PoseReg)."""
