"""Metrics: pure numpy/scipy functions of recorded data (no Warp)."""
