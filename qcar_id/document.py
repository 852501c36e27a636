"""A small document model rendered to Markdown and to single-file HTML.

The report is built as a list of blocks (headings, paragraphs, tables,
figures, code) so that the Markdown and the HTML say the same thing; the HTML
embeds the PNG figures as base64 so it is one file.
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["Document"]


@dataclass
class Document:
    """An ordered list of blocks with Markdown and HTML renderers."""

    title: str
    blocks: list[tuple] = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        self.blocks.append(("h", level, text))

    def para(self, text: str) -> None:
        self.blocks.append(("p", text))

    def bullets(self, items: list[str]) -> None:
        self.blocks.append(("ul", list(items)))

    def table(self, headers: list[str], rows: list[list], caption: str | None = None) -> None:
        self.blocks.append(("table", list(headers), [[str(c) for c in r] for r in rows], caption))

    def figure(self, path: str | Path, caption: str) -> None:
        self.blocks.append(("fig", Path(path), caption))

    def code(self, text: str) -> None:
        self.blocks.append(("code", text))

    # --- renderers ------------------------------------------------------------
    def to_markdown(self, relative_to: Path | None = None) -> str:
        out = [f"# {self.title}", ""]
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                out += ["#" * b[1] + " " + b[2], ""]
            elif kind == "p":
                out += [b[1], ""]
            elif kind == "ul":
                out += [f"- {x}" for x in b[1]] + [""]
            elif kind == "table":
                _, headers, rows, caption = b
                if caption:
                    out += [f"*{caption}*", ""]
                out.append("| " + " | ".join(headers) + " |")
                out.append("|" + "|".join("---" for _ in headers) + "|")
                out += ["| " + " | ".join(r) + " |" for r in rows]
                out.append("")
            elif kind == "fig":
                p = b[1]
                rel = p.relative_to(relative_to) if relative_to and p.is_relative_to(relative_to) else p
                out += [f"![{b[2]}]({rel.as_posix()})", "", f"*{b[2]}*", ""]
            elif kind == "code":
                out += ["```text", b[1].rstrip("\n"), "```", ""]
        return "\n".join(out)

    def to_html(self) -> str:
        esc = html.escape
        parts = [
            "<!DOCTYPE html>",
            '<html lang="en"><head><meta charset="utf-8">',
            f"<title>{esc(self.title)}</title>",
            "<style>body{font-family:sans-serif;max-width:60rem;margin:2rem auto;padding:0 1rem;"
            "line-height:1.45}table{border-collapse:collapse;margin:1rem 0}"
            "td,th{border:1px solid #bbb;padding:.25rem .6rem;text-align:right}"
            "th{background:#eee}td:first-child,th:first-child{text-align:left}"
            "img{max-width:100%}figcaption{font-style:italic;margin-bottom:1.5rem}"
            "pre{background:#f5f5f5;padding:.6rem;overflow-x:auto}</style></head><body>",
            f"<h1>{esc(self.title)}</h1>",
        ]
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                parts.append(f"<h{b[1]}>{esc(b[2])}</h{b[1]}>")
            elif kind == "p":
                parts.append(f"<p>{_inline(b[1])}</p>")
            elif kind == "ul":
                parts.append("<ul>" + "".join(f"<li>{_inline(x)}</li>" for x in b[1]) + "</ul>")
            elif kind == "table":
                _, headers, rows, caption = b
                cap = f"<caption>{esc(caption)}</caption>" if caption else ""
                head = "".join(f"<th>{_inline(h)}</th>" for h in headers)
                body = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>"
                               for r in rows)
                parts.append(f"<table>{cap}<tr>{head}</tr>{body}</table>")
            elif kind == "fig":
                data = base64.b64encode(Path(b[1]).read_bytes()).decode("ascii")
                parts.append(f'<figure><img alt="{esc(b[2])}" src="data:image/png;base64,{data}">'
                             f"<figcaption>{esc(b[2])}</figcaption></figure>")
            elif kind == "code":
                parts.append(f"<pre>{esc(b[1])}</pre>")
        parts.append("</body></html>")
        return "\n".join(parts)


def _inline(text: str) -> str:
    """Escape text and render the inline markup used: `code` spans and **bold** outside them."""
    import re

    out = []
    for i, seg in enumerate(html.escape(text).split("`")):
        out.append(f"<code>{seg}</code>" if i % 2 else
                   re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", seg))
    return "".join(out)
