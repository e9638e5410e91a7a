"""The page as one static HTML file: inline CSS, no JavaScript, no external resources; figures are the
PNG files next to it."""

from __future__ import annotations

from html import escape

from sphbench.report.page import Cell, FigureBlock, Items, Page, Paragraph, Section, Table, assign_anchors

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 2em auto; max-width: 1400px;
       padding: 0 1.5em; color: #1b1b1b; line-height: 1.45; }
h1 { font-size: 1.7em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; margin-top: 2em; }
h3 { margin-top: 1.6em; } h4 { margin-top: 1.2em; }
table { border-collapse: collapse; margin: .8em 0; font-size: .92em; }
th, td { border: 1px solid #d0d0d0; padding: .25em .6em; text-align: right; vertical-align: top; }
th { background: #f2f2f2; } td:first-child, th:first-child { text-align: left; }
td.best { background: #dff3e4; font-weight: bold; } td.missing { color: #888; font-style: italic; }
td.bad { color: #b00020; } .note { display: block; font-size: .8em; color: #555; font-weight: normal; }
caption { caption-side: bottom; text-align: left; font-size: .85em; color: #444; padding-top: .3em; }
figure { margin: 1.2em 0 2em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { font-size: .9em; color: #333; max-width: 1100px; } figcaption b { display: block; }
nav ul { columns: 2; } code { background: #f4f4f4; padding: 0 .2em; }
"""


def _cell(c: Cell, tag: str = "td") -> str:
    classes = [name for name, on in (("best", c.best), ("missing", c.missing), ("bad", c.bad)) if on]
    cls = f' class="{" ".join(classes)}"' if classes and tag == "td" else ""
    text = escape(c.text) + (" &#9733;" if c.best else "")
    note = f'<span class="note">{escape(c.note)}</span>' if c.note else ""
    return f"<{tag}{cls}>{text}{note}</{tag}>"


def _table(t: Table) -> str:
    head = "".join(f"<th>{escape(h)}</th>" for h in t.header)
    body = "\n".join("<tr>" + "".join(_cell(c) for c in row) + "</tr>" for row in t.rows)
    caption = f"<caption>{escape(t.caption)}</caption>" if t.caption else ""
    return f"<table>{caption}\n<thead><tr>{head}</tr></thead>\n<tbody>\n{body}\n</tbody></table>"


def _block(b) -> str:
    if isinstance(b, Paragraph):
        return f"<p>{escape(b.text)}</p>"
    if isinstance(b, Items):
        return "<ul>" + "".join(f"<li>{escape(i)}</li>" for i in b.items) + "</ul>"
    if isinstance(b, Table):
        return _table(b)
    if isinstance(b, FigureBlock):
        return (
            f'<figure><a href="{escape(b.src)}"><img src="{escape(b.src)}" alt="{escape(b.title)}" '
            f'loading="lazy"></a><figcaption><b>{escape(b.title)}</b>{escape(b.caption)}</figcaption></figure>'
        )
    raise TypeError(f"unknown block {type(b).__name__}")


def _section(s: Section, level: int) -> str:
    parts = [f'<section id="{s.anchor}"><h{level}>{escape(s.title)}</h{level}>']
    parts += [_block(b) for b in s.blocks]
    parts += [_section(sub, min(level + 1, 6)) for sub in s.subsections]
    parts.append("</section>")
    return "\n".join(parts)


def _toc(sections: list[Section], depth: int = 2) -> str:
    def items(secs: list[Section], d: int) -> str:
        out = []
        for s in secs:
            sub = items(s.subsections, d - 1) if d > 1 and s.subsections else ""
            out.append(f'<li><a href="#{s.anchor}">{escape(s.title)}</a>{sub}</li>')
        return "<ul>" + "".join(out) + "</ul>"

    return f"<nav><h2>Contents</h2>{items(sections, depth)}</nav>"


def render_html(page: Page) -> str:
    assign_anchors(page)
    intro = "\n".join(_block(b) for b in page.intro)
    body = "\n".join(_section(s, 2) for s in page.sections)
    return (
        f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f'<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{escape(page.title)}</title>\n<style>{CSS}</style>\n</head>\n<body>\n"
        f"<h1>{escape(page.title)}</h1>\n{intro}\n{_toc(page.sections)}\n{body}\n</body>\n</html>\n"
    )
