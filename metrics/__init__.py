"""Pose-error metrics (pure functions of poses and points, metres; no I/O, no torch)."""
