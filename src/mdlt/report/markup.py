"""The report's blocks (headings, paragraphs, lists, tables, images, a video) rendered to Markdown and
to self-contained HTML, from the same list, so that the two never disagree."""

from __future__ import annotations

import html
import re


def to_markdown(blocks: list[tuple]) -> str:
    lines: list[str] = []
    for kind, *body in blocks:
        if kind == "h":
            lines += ["#" * body[0] + " " + body[1], ""]
        elif kind == "p":
            lines += [body[0], ""]
        elif kind == "ul":
            lines += [f"* {item}" for item in body[0]] + [""]
        elif kind == "table":
            header, rows = body
            lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            lines += ["| " + " | ".join(row) + " |" for row in rows] + [""]
        elif kind == "img":
            lines += [f"![{body[1]}]({body[0]})", ""]
        elif kind == "video":
            lines += [f"[{body[1]}]({body[0]})", ""]
    return "\n".join(lines)


def _inline_html(text: str) -> str:
    """Escaped text with Markdown's **bold** and `code` turned into tags."""
    text = html.escape(text)
    text = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", text)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", text)


def to_html(blocks: list[tuple], title: str) -> str:
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        f"<title>{html.escape(title)}</title>",
        "<style>body{font-family:sans-serif;max-width:70em;margin:2em auto;padding:0 1em}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:.25em .6em;"
        "text-align:right}td:first-child,th:first-child{text-align:left}img,video{max-width:100%}</style>",
        "</head>",
        "<body>",
    ]
    for kind, *body in blocks:
        if kind == "h":
            parts.append(f"<h{body[0]}>{_inline_html(body[1])}</h{body[0]}>")
        elif kind == "p":
            parts.append(f"<p>{_inline_html(body[0])}</p>")
        elif kind == "ul":
            parts.append("<ul>" + "".join(f"<li>{_inline_html(i)}</li>" for i in body[0]) + "</ul>")
        elif kind == "table":
            header, rows = body
            parts.append(
                "<table><thead><tr>" + "".join(f"<th>{_inline_html(h)}</th>" for h in header) + "</tr></thead><tbody>"
            )
            parts += ["<tr>" + "".join(f"<td>{_inline_html(c)}</td>" for c in row) + "</tr>" for row in rows]
            parts.append("</tbody></table>")
        elif kind == "img":
            parts.append(f'<p><img src="{html.escape(body[0])}" alt="{html.escape(body[1])}"></p>')
        elif kind == "video":
            parts.append(f'<p><video controls src="{html.escape(body[0])}">{html.escape(body[1])}</video></p>')
    parts += ["</body>", "</html>", ""]
    return "\n".join(parts)
