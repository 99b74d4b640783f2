"""One table type and its renderers: Markdown, LaTeX, and a self-contained HTML page from Markdown.

Cells hold Markdown inline text; a cell that links somewhere holds `Link`s instead of Markdown link syntax,
so the LaTeX of the same table shows the link's text alone.
"""

from __future__ import annotations

import base64
import html
import mimetypes
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

from markdown_it import MarkdownIt
from markdown_it.renderer import RendererHTML
from markdown_it.token import Token
from markdown_it.utils import EnvType, OptionsDict


@dataclass(frozen=True)
class Link:
    """Cell text that points somewhere (a run folder, relative to the report)."""

    text: str
    """What the reader sees."""
    href: str
    """Where it points."""


Cell = str | Link | tuple[Link, ...]
"""A cell: text, one link, or a comma-separated list of links."""


@dataclass(frozen=True)
class Table:
    """A table: named columns and rows of cells, one per column."""

    head: tuple[str, ...]
    """Column names."""
    rows: tuple[tuple[Cell, ...], ...]
    """Body rows, in order."""

    @classmethod
    def of(cls, head: Iterable[str], rows: Iterable[Iterable[Cell]]) -> Table:
        """A table from any iterables (the fields are tuples so a table is immutable)."""
        return cls(tuple(head), tuple(tuple(r) for r in rows))

    def drop(self, column: str) -> Table:
        """The table without the column named `column`."""
        i = self.head.index(column)
        return Table(self.head[:i] + self.head[i + 1:], tuple(r[:i] + r[i + 1:] for r in self.rows))


def _md_cell(cell: Cell) -> str:
    if isinstance(cell, Link):
        return f"[{cell.text}]({cell.href})"
    if isinstance(cell, tuple):
        return ", ".join(_md_cell(c) for c in cell)
    return cell


def _text_cell(cell: Cell) -> str:
    if isinstance(cell, Link):
        return cell.text
    if isinstance(cell, tuple):
        return ", ".join(c.text for c in cell)
    return cell


def markdown(table: Table) -> str:
    """The table as a pipe table (no trailing newline)."""
    lines = ["| " + " | ".join(table.head) + " |", "|" + "---|" * len(table.head)]
    return "\n".join(lines + ["| " + " | ".join(_md_cell(c) for c in r) + " |" for r in table.rows])


def latex_escape(text: str) -> str:
    """Plain text as LaTeX text (the characters run names, units and intervals use)."""
    return (text.replace("\\", "\\textbackslash{}").replace("_", "\\_").replace("%", "\\%")
            .replace("±", "$\\pm$").replace("&", "\\&").replace("#", "\\#"))


def latex(table: Table, escape: bool = True) -> str:
    """The table as a booktabs tabular of left-aligned columns; links show their text. `escape=False`
    for cells that are LaTeX already."""
    def cell(c: Cell) -> str:
        return latex_escape(_text_cell(c)) if escape else _text_cell(c)

    body = [" & ".join(cell(c) for c in r) + " \\\\" for r in table.rows]
    return "\n".join(["\\begin{tabular}{" + "l" * len(table.head) + "}", "\\toprule",
                      " & ".join(cell(h) for h in table.head) + " \\\\", "\\midrule", *body, "\\bottomrule",
                      "\\end{tabular}"])


STYLE = ("body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse;"
         "margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}img{max-width:100%}")


def _data_uri(base: Path, src: str) -> str:
    path = base / unquote(src)  # the parser percent-encodes the link; the file has the raw name
    data = path.read_bytes() if path.is_file() else b""
    mime = mimetypes.guess_type(path.name)[0] or "image/png"
    return f"data:{mime};base64,{base64.b64encode(data).decode()}"


def html_page(text: str, base: Path, title: str) -> str:
    """A self-contained page of the Markdown `text`: CommonMark plus pipe tables, raw HTML escaped, and
    every image read from `base` and embedded as base64 (empty when the file is missing), so the page
    shows its figures wherever it is copied."""
    md = MarkdownIt("commonmark", {"html": False}).enable("table")

    def image(self: RendererHTML, tokens: Sequence[Token], idx: int, options: OptionsDict,
              env: EnvType) -> str:
        tokens[idx].attrSet("src", _data_uri(base, tokens[idx].attrGet("src") or ""))
        return self.image(tokens, idx, options, env)

    md.add_render_rule("image", image)
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{STYLE}</style></head><body>{md.render(text)}</body></html>\n")
