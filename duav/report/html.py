"""A minimal self-contained HTML page: headings, notes, tables, images (no scripts, no CDN)."""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

CSS = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.5em; } h2 { border-bottom: 1px solid #ccc; margin-top: 2em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.9em; }
td, th { border: 1px solid #ccc; padding: 2px 8px; text-align: right; }
th { background: #f0f0f0; } td.l, th.l { text-align: left; }
.note { color: #666; font-style: italic; } .warn { color: #a00; }
img { max-width: 100%; border: 1px solid #eee; }
"""


def fmt(v: Any, digits: int = 4) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        return f"{v:.{digits}g}" if abs(v) < 1e5 else f"{v:.4e}"
    return str(v)


class Page:
    def __init__(self, title: str) -> None:
        self.title = title
        self.parts: list[str] = [f"<h1>{html.escape(title)}</h1>"]

    def h2(self, text: str) -> None:
        anchor = "".join(c if c.isalnum() else "-" for c in text.lower())
        self.parts.append(f'<h2 id="{anchor}">{html.escape(text)}</h2>')

    def h3(self, text: str) -> None:
        self.parts.append(f"<h3>{html.escape(text)}</h3>")

    def p(self, text: str) -> None:
        self.parts.append(f"<p>{html.escape(text)}</p>")

    def note(self, text: str, warn: bool = False) -> None:
        self.parts.append(f'<p class="{"warn" if warn else "note"}">{html.escape(text)}</p>')

    def table(self, headers: Sequence[str], rows: Sequence[Sequence[Any]],
              left_cols: int = 1) -> None:
        def cell(tag: str, i: int, v: Any) -> str:
            cls = ' class="l"' if i < left_cols else ""
            return f"<{tag}{cls}>{html.escape(fmt(v))}</{tag}>"

        head = "".join(cell("th", i, h) for i, h in enumerate(headers))
        body = "".join("<tr>" + "".join(cell("td", i, v) for i, v in enumerate(r)) + "</tr>"
                       for r in rows)
        self.parts.append(f"<table><tr>{head}</tr>{body}</table>")

    def img(self, name: str, alt: str) -> None:
        self.parts.append(f'<p><img src="{html.escape(name)}" alt="{html.escape(alt)}"></p>')

    def links(self, items: Sequence[tuple[str, str]]) -> None:
        lis = "".join(f'<li><a href="{html.escape(href)}">{html.escape(text)}</a></li>'
                      for text, href in items)
        self.parts.append(f"<ul>{lis}</ul>")

    def write(self, path: Path) -> Path:
        doc = ("<!DOCTYPE html><html><head><meta charset=\"utf-8\">"
               f"<title>{html.escape(self.title)}</title><style>{CSS}</style></head><body>"
               + "\n".join(self.parts) + "</body></html>\n")
        path.write_text(doc, encoding="utf-8")
        return path
