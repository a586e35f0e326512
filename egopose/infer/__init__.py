"""Inference: running a trained policy over a video, with the paper's fail-safe (Sec. 3.3)."""
