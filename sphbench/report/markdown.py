"""The page as Markdown (GitHub-flavoured tables), with the same content as the HTML page."""

from __future__ import annotations

from sphbench.report.page import Cell, FigureBlock, Items, Page, Paragraph, Section, Table, assign_anchors


def _esc(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _cell(c: Cell) -> str:
    text = _esc(c.text)
    if c.best:
        text = f"**{text}** ★"
    elif c.missing:
        text = f"*{text}*"
    if c.note:
        text += f" ({_esc(c.note)})"
    return text


def _table(t: Table) -> str:
    lines = [
        "| " + " | ".join(_esc(h) for h in t.header) + " |",
        "|" + "|".join("---" if i == 0 else "---:" for i in range(len(t.header))) + "|",
    ]
    lines += ["| " + " | ".join(_cell(c) for c in row) + " |" for row in t.rows]
    if t.caption:
        lines += ["", f"*{_esc(t.caption)}*"]
    return "\n".join(lines)


def _block(b) -> str:
    if isinstance(b, Paragraph):
        return b.text
    if isinstance(b, Items):
        return "\n".join(f"- {i}" for i in b.items)
    if isinstance(b, Table):
        return _table(b)
    if isinstance(b, FigureBlock):
        return f"![{b.title}]({b.src})\n\n**{b.title}.** {b.caption}"
    raise TypeError(f"unknown block {type(b).__name__}")


def _section(s: Section, level: int) -> str:
    parts = [f'<a id="{s.anchor}"></a>\n\n{"#" * level} {s.title}']
    parts += [_block(b) for b in s.blocks]
    parts += [_section(sub, min(level + 1, 6)) for sub in s.subsections]
    return "\n\n".join(parts)


def render_markdown(page: Page) -> str:
    assign_anchors(page)
    toc = "\n".join(f"- [{s.title}](#{s.anchor})" for s in page.sections)
    parts = [
        f"# {page.title}",
        *(_block(b) for b in page.intro),
        "## Contents",
        toc,
        *(_section(s, 2) for s in page.sections),
    ]
    return "\n\n".join(parts) + "\n"
