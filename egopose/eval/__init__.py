"""Evaluation: the paper's metrics (Sec. 4.3), baselines and experiment tables."""
