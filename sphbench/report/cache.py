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
from pathlib import Path
from typing import Any

from sphbench.atomic import write_bytes

MANIFEST_NAME = "manifest.json"
#: bump when the manifest layout changes (an old manifest is then ignored: everything is redrawn)
MANIFEST_VERSION = 2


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


def _entries(raw: Any) -> dict[str, dict[str, Any]]:
    """The well-formed entries of a manifest table (anything else in a hand-edited or corrupt manifest is
    ignored: the worst it can cause is a redraw)."""
    if not isinstance(raw, dict):
        return {}
    return {k: v for k, v in raw.items() if isinstance(k, str) and isinstance(v, dict)}


class Manifest:
    """``manifest.json`` of one report folder: ``figures`` (relative path -> key, what it shows and the
    SHA-256 of the file as written), ``pages`` (index files -> SHA-256 as written) and ``files`` (absolute
    path of a run file -> size, mtime and SHA-256).

    The report deletes or overwrites only what this manifest proves it wrote: a path inside the folder's
    ``figures/``, whose content is still the digest recorded when it was written."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.path = self.folder / MANIFEST_NAME
        self.figures: dict[str, dict[str, Any]] = {}
        self.files: dict[str, dict[str, Any]] = {}
        self.pages: dict[str, str] = {}
        self.previous_figures: dict[str, dict[str, Any]] = {}
        self.previous_pages: dict[str, str] = {}
        try:
            raw = json.loads(self.path.read_text())
        except (OSError, ValueError):
            raw = {}
        # a manifest that exists but cannot be read as one (corrupt, hand-edited, another layout) still marks
        # the folder as a report's: its pages may be rewritten, none of its figures deleted
        self.unreadable = self.path.is_file() and not (
            isinstance(raw, dict) and raw.get("version") == MANIFEST_VERSION and isinstance(raw.get("pages"), dict)
        )
        if isinstance(raw, dict) and raw.get("version") == MANIFEST_VERSION:
            self.previous_figures = {k: v for k, v in _entries(raw.get("figures")).items() if self._owned_path(k)}
            self.files = {k: v for k, v in _entries(raw.get("files")).items() if isinstance(v.get("sha256"), str)}
            pages = raw.get("pages")
            if isinstance(pages, dict):
                self.previous_pages = {k: v for k, v in pages.items() if isinstance(v, str)}
        # a manifest of the layout before page digests: its index files are sphbench's (none of its
        # figures can be proven unchanged, so they are redrawn and none is deleted)
        self.legacy = isinstance(raw, dict) and raw.get("version") == 1

    def _owned_path(self, rel: str) -> bool:
        """``rel`` names a PNG inside this folder's ``figures/`` (no other place can be ours): relative, no
        '..', no link leading out."""
        parts = Path(rel).parts
        if (
            len(parts) < 2
            or parts[0] != "figures"
            or not rel.endswith(".png")
            or Path(rel).is_absolute()
            or any(p in ("..", ".") or p.startswith(".") for p in parts)
        ):
            return False
        figures = (self.folder / "figures").resolve()
        return figures in (self.folder / rel).resolve().parents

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

    def _unchanged(self, rel: str, recorded: Any) -> bool:
        target = self.folder / rel
        return isinstance(recorded, str) and target.is_file() and file_sha256(target) == recorded

    def is_fresh(self, rel: str, key: str) -> bool:
        """The figure file exists as written and was drawn from exactly these inputs."""
        entry = self.previous_figures.get(rel)
        if not entry:
            return False
        return entry.get("key") == key and self._unchanged(rel, entry.get("sha256"))

    def record(self, rel: str, key: str, shows: list[str]) -> None:
        """A figure this report drew or reused, as it is on disk now."""
        self.figures[rel] = {"key": key, "shows": shows, "sha256": file_sha256(self.folder / rel)}

    def keep_previous(self, rel: str) -> bool:
        """Keep an earlier report's copy of a figure that could not be redrawn (True if there is one)."""
        entry = self.previous_figures.get(rel)
        if entry and self._unchanged(rel, entry.get("sha256")):
            self.figures[rel] = entry
            return True
        return False

    def stale_figures(self) -> list[str]:
        """Figures an earlier report wrote that this one no longer has and that nobody changed since: safe to
        delete, we made them. A figure of a manifest that recorded no digest, or whose file was replaced, is
        left alone."""
        return [
            rel
            for rel, entry in self.previous_figures.items()
            if rel not in self.figures and self._unchanged(rel, entry.get("sha256"))
        ]

    def foreign_pages(self, names: tuple[str, ...]) -> list[str]:
        """Index files in the folder that this report did not write (or that were edited since)."""
        if self.legacy or self.unreadable:
            return []
        return [n for n in names if (self.folder / n).exists() and not self._unchanged(n, self.previous_pages.get(n))]

    def record_page(self, name: str) -> None:
        self.pages[name] = file_sha256(self.folder / name)

    def save(self, used_files: set[str]) -> None:
        files = {p: v for p, v in self.files.items() if p in used_files}
        doc = {"version": MANIFEST_VERSION, "figures": self.figures, "pages": self.pages, "files": files}
        write_bytes(self.path, (json.dumps(doc, indent=1, sort_keys=True) + "\n").encode())
