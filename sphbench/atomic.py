"""Atomic file writes: every file sphbench writes (run files, ratings, relaxed states, checkpoints, figures,
pages) goes to a temporary file in the target's folder and is renamed over the target, so a reader (or a
kill at any moment) sees the old file or the new one, never half of one. One writer for the whole project.

No fsync: the rename is atomic for the processes of one machine, which is what a kill needs; a power cut
may lose the newest file (a run is then computed again).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


@contextmanager
def atomic_path(path: Path, suffix: str = ".tmp") -> Iterator[Path]:
    """A temporary path beside ``path`` to write to (by any library); renamed over ``path`` when the block
    ends without an error, removed when it raises. The folder is made if missing; the file ends mode 0644."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes(path: Path, data: bytes) -> None:
    """``data`` written to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: Path, text: str) -> None:
    """``text`` (UTF-8) written to ``path`` atomically."""
    write_bytes(path, text.encode("utf-8"))


def write_png(fig: Any, path: Path, dpi: int, software: str = "sphbench") -> None:
    """A matplotlib figure written to ``path`` as a PNG atomically (no pyplot needed)."""
    with atomic_path(path, suffix=".png.tmp") as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, metadata={"Software": software})


__all__ = ["atomic_path", "write_bytes", "write_png", "write_text"]
