"""The report folder's manifest: which figure files exist, and from what.

A figure's *key* is a digest of everything it is drawn from: the content digests of the run files it
shows (or of the data it plots), its maker's name and version, and the drawing settings. A rerun on an
unchanged store finds every key in the manifest and draws nothing. Content digests are SHA-256 of the
file bytes, kept in the manifest with the file's size and modification time, so an unchanged file is not
read again; a file rewritten in place (``sphbench metrics``) gets a new digest.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

MANIFEST_NAME = "manifest.json"
#: bump when the manifest layout changes (an old manifest is then ignored: everything is redrawn)
MANIFEST_VERSION = 1


def digest_text(*parts: Any) -> str:
    """A stable digest of JSON-serialisable parts."""
    text = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def file_sha256(path: Path, chunk: int = 1 << 22) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class Manifest:
    """``manifest.json`` of one report folder: ``figures`` (relative path -> key and what it shows) and
    ``files`` (absolute path of a run file -> size, mtime and SHA-256)."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.path = self.folder / MANIFEST_NAME
        self.figures: dict[str, dict[str, Any]] = {}
        self.files: dict[str, dict[str, Any]] = {}
        self.previous_figures: dict[str, dict[str, Any]] = {}
        try:
            raw = json.loads(self.path.read_text())
        except (OSError, ValueError):
            raw = {}
        if isinstance(raw, dict) and raw.get("version") == MANIFEST_VERSION:
            if isinstance(raw.get("figures"), dict):
                self.previous_figures = raw["figures"]
            if isinstance(raw.get("files"), dict):
                self.files = raw["files"]

    def file_digest(self, path: Path) -> str:
        """SHA-256 of a file's content; read only if its size or modification time changed."""
        path = Path(path).absolute()
        st = path.stat()
        known = self.files.get(str(path))
        if known and known.get("size") == st.st_size and known.get("mtime_ns") == st.st_mtime_ns:
            return str(known["sha256"])
        digest = file_sha256(path)
        self.files[str(path)] = {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "sha256": digest}
        return digest

    def is_fresh(self, rel: str, key: str) -> bool:
        """The figure file exists and was drawn from exactly these inputs."""
        entry = self.previous_figures.get(rel)
        return bool(entry) and entry.get("key") == key and (self.folder / rel).is_file()

    def record(self, rel: str, key: str, shows: list[str]) -> None:
        self.figures[rel] = {"key": key, "shows": shows}

    def stale_figures(self) -> list[str]:
        """Figures an earlier report wrote that this one no longer has (safe to delete: we made them)."""
        return [rel for rel in self.previous_figures if rel not in self.figures]

    def save(self, used_files: set[str]) -> None:
        files = {p: v for p, v in self.files.items() if p in used_files}
        doc = {"version": MANIFEST_VERSION, "figures": self.figures, "files": files}
        write_atomic(self.path, (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())
