"""A self-contained HTML page: inline CSS, no script, images as PNG files in the page's own
folder (relative links), so it opens from disk with no network request.

Table cells carry their exact value (``data-key``: the record's field, ``data-value``: its
JSON) beside the rounded text, so the page can be checked against the records it shows.
"""

from __future__ import annotations

import html
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

STYLE = """
body { font-family: sans-serif; margin: 1.5em auto; max-width: 1240px; padding: 0 1em;
       color: #222; line-height: 1.4; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; padding-bottom: .2em; }
table { border-collapse: collapse; margin: .6em 0 1.2em; font-size: .92em; }
th, td { border: 1px solid #ccc; padding: .25em .55em; text-align: right; }
th { background: #f0f3f7; } td.text, th.text { text-align: left; }
th.group { text-align: center; }
tr.below td { background: #fde2e2; }
img { max-width: 100%; height: auto; display: block; margin: .5em 0; }
img[usemap] { max-width: none; }  /* links over it are in its own pixels: never scaled */
div.wide { overflow-x: auto; }
pre { background: #f6f6f6; padding: .6em; overflow-x: auto; font-size: .85em; }
pre.commands { white-space: pre-wrap; overflow-wrap: anywhere; }
td.text { white-space: nowrap; }
code { background: #f3f3f3; padding: 0 .2em; }
nav a { margin-right: .8em; } .note { color: #555; font-size: .92em; }
section.node { border-left: 3px solid #9ab; padding-left: .8em; margin: 1em 0; }
"""


@dataclass(frozen=True)
class Column:
    """One column of a table: the record's field, its header and how its value reads."""

    key: str
    header: str
    text: Callable[[Any], str] = str
    align_left: bool = False
    group: str = ""
    """A header over this column and its neighbours of the same group."""


@dataclass(frozen=True)
class Section:
    anchor: str
    title: str
    body: str


def esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def number(fmt: str) -> Callable[[Any], str]:
    """A cell's text: ``value`` in ``fmt``, empty for None."""
    return lambda value: "" if value is None else format(value, fmt)


def table(columns: Sequence[Column], rows: Sequence[dict[str, Any]], row_class:
          Callable[[dict[str, Any]], str] | None = None, table_id: str | None = None) -> str:
    """An HTML table of ``rows``; every cell names its field and holds its exact value."""
    head = _head(columns)
    body = []
    for row in rows:
        cls = row_class(row) if row_class else ""
        cells = "".join(
            f'<td class="{"text" if c.align_left else "num"}" data-key="{esc(c.key)}" '
            f"data-value=\"{esc(json.dumps(row.get(c.key), default=str))}\">"
            f"{c.text(row.get(c.key))}</td>" for c in columns)
        body.append(f'<tr class="{cls}">{cells}</tr>' if cls else f"<tr>{cells}</tr>")
    ident = f' id="{esc(table_id)}"' if table_id else ""
    return f"<table{ident}><thead>{head}</thead><tbody>{''.join(body)}</tbody></table>"


def _head(columns: Sequence[Column]) -> str:
    """One header row, or two where columns are grouped (the group over its columns)."""
    def th(c: Column, extra: str = "") -> str:
        return (f'<th class="{"text" if c.align_left else "num"}" scope="col"{extra}>'
                f"{esc(c.header)}</th>")

    if not any(c.group for c in columns):
        return f"<tr>{''.join(th(c) for c in columns)}</tr>"
    top, below = [], []
    n = 0
    while n < len(columns):
        c = columns[n]
        if not c.group:
            top.append(th(c, ' rowspan="2"'))
            n += 1
            continue
        span = [x for x in columns[n:]]
        span = span[:next((i for i, x in enumerate(span) if x.group != c.group), len(span))]
        top.append(f'<th class="group" scope="colgroup" colspan="{len(span)}">'
                   f"{esc(c.group)}</th>")
        below += [th(x) for x in span]
        n += len(span)
    return f"<tr>{''.join(top)}</tr><tr>{''.join(below)}</tr>"


def image(src: Path | str, alt: str, usemap: str | None = None) -> str:
    """An image of the page's folder, by its file name."""
    mapped = f' usemap="#{esc(usemap)}"' if usemap else ""
    return f'<img src="{esc(Path(src).name)}" alt="{esc(alt)}"{mapped}>'


def image_map(name: str, areas: Sequence[tuple[str, str, tuple[int, int, int, int]]]) -> str:
    """Links over regions of an image: (anchor, title, (left, top, right, bottom) pixels)."""
    links = "".join(f'<area shape="rect" coords="{",".join(str(v) for v in box)}" '
                    f'href="#{esc(anchor)}" alt="{esc(title)}" title="{esc(title)}">'
                    for anchor, title, box in areas)
    return f'<map name="{esc(name)}">{links}</map>'


def pre(text: str, css_class: str | None = None) -> str:
    cls = f' class="{esc(css_class)}"' if css_class else ""
    return f"<pre{cls}>{esc(text)}</pre>"


def render(title: str, sections: Sequence[Section], intro: str = "") -> str:
    """The whole page: a title, links to its sections, the sections."""
    nav = " ".join(f'<a href="#{esc(s.anchor)}">{esc(s.title)}</a>' for s in sections)
    parts = [f'<section id="{esc(s.anchor)}"><h2>{esc(s.title)}</h2>{s.body}</section>'
             for s in sections]
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{esc(title)}</title><style>{STYLE}</style></head><body>"
            f"<h1>{esc(title)}</h1>{intro}<nav>{nav}</nav>{''.join(parts)}</body></html>\n")
