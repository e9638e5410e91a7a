"""Run a benchmark script against another checkout of sphbench (e.g. a ``git worktree`` of an older
commit), side by side with the installed one: drops the editable install's import hook, so that the
tree on ``PYTHONPATH`` is what gets imported. Run it from outside either tree:

    cd /tmp && PYTHONPATH=OLD:OLD/plugins python NEW/benchmarks/run_tree.py OLD/benchmarks/bench_step.py ARGS
"""

from __future__ import annotations

import runpy
import sys

if __name__ == "__main__":
    sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in repr(f).lower()]
    script = sys.argv[1]
    sys.argv = sys.argv[1:]
    runpy.run_path(script, run_name="__main__")
