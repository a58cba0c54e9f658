"""A self-contained HTML page (figures inlined as PNG data URIs, no external resource) from
sections of paper-style tables, figures and paragraphs."""
from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

from ugna.report.tables import Table, table_html, table_markdown

STYLE = """body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222;line-height:1.4}
table{border-collapse:collapse;margin:1em 0;font-size:13px}caption{font-weight:bold;text-align:left;
padding:4px 0}th,td{border:1px solid #bbb;padding:3px 7px;text-align:right}th{background:#f0f0f0}
td:first-child,th:first-child{text-align:left}img{max-width:100%;border:1px solid #ddd}
.note{font-size:12px;color:#555;margin:0}figure{margin:1.5em 0}figcaption{font-size:13px;color:#333}"""

CHECK = """window.addEventListener('load',function(){var im=document.images,b=0;
for(var i=0;i<im.length;i++){if(!im[i].complete||im[i].naturalWidth===0){b++;}}
document.body.setAttribute('data-images',im.length);document.body.setAttribute('data-broken',b);});"""
"""Marks on <body> how many images the page has and how many failed to decode (a headless
browser's dumped DOM shows both: the report's own load check)."""


@dataclass
class Figure:
    path: Path
    caption: str


@dataclass
class Section:
    """A heading and its content, in order: paragraphs (str), tables and figures."""

    heading: str
    items: list = field(default_factory=list)


def _figure_html(f: Figure) -> str:
    data = base64.b64encode(Path(f.path).read_bytes()).decode()
    return (f"<figure><img alt='{html.escape(f.caption)}' src='data:image/png;base64,{data}'>"
            f"<figcaption>{html.escape(f.caption)}</figcaption></figure>")


def page_html(title: str, sections: list[Section]) -> str:
    body = [f"<h1>{html.escape(title)}</h1>"]
    for s in sections:
        body.append(f"<h2>{html.escape(s.heading)}</h2>")
        for item in s.items:
            if isinstance(item, Table):
                body.append(table_html(item))
            elif isinstance(item, Figure):
                body.append(_figure_html(item))
            else:
                body.append(f"<p>{html.escape(str(item))}</p>")
    return ("<!DOCTYPE html><html><head><meta charset='utf-8'>"
            f"<title>{html.escape(title)}</title><style>{STYLE}</style>"
            f"<script>{CHECK}</script></head><body>{''.join(body)}</body></html>\n")


def page_markdown(title: str, sections: list[Section], base: Path) -> str:
    """The same page as Markdown; figures are linked relative to `base` (the report folder)."""
    lines = [f"# {title}", ""]
    for s in sections:
        lines += [f"## {s.heading}", ""]
        for item in s.items:
            if isinstance(item, Table):
                lines += [table_markdown(item), ""]
            elif isinstance(item, Figure):
                lines += [f"![{item.caption}]({Path(item.path).relative_to(base)})", "",
                          f"*{item.caption}*", ""]
            else:
                lines += [str(item), ""]
    return "\n".join(lines)
