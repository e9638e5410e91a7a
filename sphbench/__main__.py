"""``python -m sphbench``: the same CLI as the ``sphbench`` console script (useful where the script's
bin directory is not on PATH, e.g. a ``pip install --target`` copy)."""

from sphbench.cli import main

main()
