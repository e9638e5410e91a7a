"""The report page as data: sections of paragraphs, tables and figures, rendered once as HTML
(:mod:`sphbench.report.html`) and once as Markdown (:mod:`sphbench.report.markdown`), so the two
always hold the same content."""

from __future__ import annotations

import re
from dataclasses import dataclass, field


@dataclass
class Cell:
    text: str
    best: bool = False  # the best value of its row
    missing: bool = False  # not run / no value
    bad: bool = False  # unstable, differs, or otherwise a warning
    note: str = ""  # small text under the value (e.g. a score)


@dataclass
class Table:
    header: list[str]
    rows: list[list[Cell]]
    caption: str = ""
    #: rows that are only a label (e.g. "not run"), rendered greyed
    first_column_header: bool = True


@dataclass
class Paragraph:
    text: str


@dataclass
class Items:
    items: list[str]


@dataclass
class FigureBlock:
    src: str  # path relative to the page
    title: str
    caption: str


@dataclass
class Section:
    title: str
    blocks: list = field(default_factory=list)
    subsections: list[Section] = field(default_factory=list)
    anchor: str = ""  # set by :func:`assign_anchors`

    def add(self, *blocks) -> Section:
        self.blocks.extend(blocks)
        return self

    def sub(self, title: str) -> Section:
        s = Section(title)
        self.subsections.append(s)
        return s


@dataclass
class Page:
    title: str
    intro: list
    sections: list[Section]


def assign_anchors(page: Page) -> None:
    """Give every section a unique HTML id (and Markdown anchor) made from its title."""
    used: set[str] = set()

    def visit(section: Section) -> None:
        base = re.sub(r"[^a-z0-9]+", "-", section.title.lower()).strip("-") or "section"
        anchor, k = base, 2
        while anchor in used:
            anchor, k = f"{base}-{k}", k + 1
        used.add(anchor)
        section.anchor = anchor
        for sub in section.subsections:
            visit(sub)

    for s in page.sections:
        visit(s)


def cell(text: str = "", **kw) -> Cell:
    return Cell(text, **kw)


def number(value: float, fmt: str = "{:.3g}", missing: str = "not run", **kw) -> Cell:
    import math

    if value is None or not math.isfinite(value):
        return Cell(missing, missing=True, **kw)
    return Cell(fmt.format(value), **kw)
