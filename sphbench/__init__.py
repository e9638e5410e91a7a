"""sphbench: a benchmark harness for SPH pressure solvers and boundary handling methods."""

__version__ = "0.1.0"
