"""Tables: Markdown from lists of row dicts, and paper-style `Table`s (best in bold, second
underlined) written as Markdown, HTML and CSV."""
from __future__ import annotations

import csv
import html
import io
from dataclasses import dataclass, field


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.2f}" if abs(v) < 1e5 else f"{v:.3g}"
    return str(v)


def markdown_table(rows: list[dict], columns: list[str] | None = None) -> str:
    if not rows:
        return "(no rows)"
    cols = columns or list(rows[0])
    out = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    out += ["| " + " | ".join(_cell(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(out)


@dataclass
class Cell:
    """One table cell: its text, and its rank among the cells of its column that are ranked
    (1 = best: bold; 2 = second: underlined; 0 = not marked)."""

    text: str
    mark: int = 0


@dataclass
class Table:
    """A paper-style table: a caption, a header, rows of cells, and notes under it."""

    caption: str
    header: list[str]
    rows: list[list[Cell]]
    notes: list[str] = field(default_factory=list)
    name: str = "table"
    """File stem of its CSV (``NAME.csv``)."""


def mark_best(values: list[float | None], higher: bool = True) -> list[int]:
    """Per value: 1 for the best, 2 for the second best (ties share a rank; None unranked;
    nothing is marked when fewer than two values are given)."""
    present = sorted({v for v in values if v is not None}, reverse=higher)
    if len([v for v in values if v is not None]) < 2:
        return [0] * len(values)
    best = present[:2]
    return [0 if v is None else (best.index(v) + 1 if v in best else 0) for v in values]


def table_markdown(t: Table) -> str:
    def cell(c: Cell) -> str:
        return f"**{c.text}**" if c.mark == 1 else f"<u>{c.text}</u>" if c.mark == 2 else c.text

    lines = [f"**{t.caption}**", "", "| " + " | ".join(t.header) + " |",
             "|" + "|".join("---" for _ in t.header) + "|"]
    lines += ["| " + " | ".join(cell(c) for c in r) + " |" for r in t.rows]
    return "\n".join(lines + ([""] + t.notes if t.notes else []))


def table_html(t: Table) -> str:
    def cell(c: Cell) -> str:
        text = html.escape(c.text)
        return f"<b>{text}</b>" if c.mark == 1 else f"<u>{text}</u>" if c.mark == 2 else text

    head = "".join(f"<th>{html.escape(h)}</th>" for h in t.header)
    body = "".join("<tr>" + "".join(f"<td>{cell(c)}</td>" for c in r) + "</tr>" for r in t.rows)
    notes = "".join(f"<p class='note'>{html.escape(n)}</p>" for n in t.notes)
    return (f"<table id='{html.escape(t.name)}'><caption>{html.escape(t.caption)}</caption>"
            f"<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>{notes}")


def table_csv(t: Table) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(t.header)
    w.writerows([c.text for c in r] for r in t.rows)
    return buf.getvalue()
