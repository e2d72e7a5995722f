"""Turn the study's report.md into one self-contained HTML file (figures embedded as data URIs).

Only the Markdown the report itself writes is understood: headings, tables, images, block
quotes, bullet lists, fenced code and paragraphs with `code`, **bold** and [links](...).
"""
from __future__ import annotations

import base64
import html
import mimetypes
import re
from pathlib import Path

_IMG = re.compile(r"!\[([^\]]*)\]\(([^)]+)\)")
_LINK = re.compile(r"\[([^\]]+)\]\(([^)]+)\)")

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
table{border-collapse:collapse;margin:1em 0;font-size:.92em}th,td{border:1px solid #ccc;padding:.3em .6em;
text-align:right}th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}
img{max-width:100%;border:1px solid #eee;margin:.5em 0}figure{margin:1em 0}figcaption{color:#555;font-size:.9em}
blockquote{border-left:4px solid #e0a000;background:#fff8e0;margin:1em 0;padding:.5em 1em}
code{background:#f4f4f4;padding:0 .2em}h2{border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:2em}
"""


def _inline(text: str, base: Path) -> str:
    out, pos = [], 0
    for m in _IMG.finditer(text):
        out.append(_fmt(text[pos:m.start()]))
        out.append(_image(m.group(1), m.group(2), base))
        pos = m.end()
    out.append(_fmt(text[pos:]))
    return "".join(out)


def _fmt(text: str) -> str:
    s = html.escape(text)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    s = re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", s)
    s = re.sub(r"(?<![*\w])\*([^*]+)\*(?!\w)", r"<i>\1</i>", s)
    return _LINK.sub(lambda m: f'<a href="{m.group(2)}">{m.group(1)}</a>', s)


def _image(alt: str, src: str, base: Path) -> str:
    path = (base / src) if not Path(src).is_absolute() else Path(src)
    if path.is_file():
        mime = mimetypes.guess_type(path.name)[0] or "image/png"
        data = base64.b64encode(path.read_bytes()).decode()
        src_attr = f"data:{mime};base64,{data}"
    else:
        src_attr = html.escape(src)
    return f'<img alt="{html.escape(alt)}" src="{src_attr}">'


def markdown_to_html(md: str, base: Path, title: str = "usv-nmpc report") -> str:
    lines = md.splitlines()
    out: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("```"):
            j = i + 1
            while j < len(lines) and not lines[j].startswith("```"):
                j += 1
            out.append("<pre><code>" + html.escape("\n".join(lines[i + 1:j])) + "</code></pre>")
            i = j + 1
            continue
        m = re.match(r"^(#{1,6})\s+(.*)", line)
        if m:
            n = len(m.group(1))
            out.append(f"<h{n}>{_inline(m.group(2), base)}</h{n}>")
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(lines[i])
                i += 1
            out.append(_table(rows, base))
            continue
        elif line.startswith(">"):
            block = []
            while i < len(lines) and lines[i].startswith(">"):
                block.append(lines[i].lstrip("> "))
                i += 1
            out.append("<blockquote>" + _inline(" ".join(block), base) + "</blockquote>")
            continue
        elif re.match(r"^\s*[-*] ", line):
            items = []
            while i < len(lines) and re.match(r"^\s*[-*] ", lines[i]):
                items.append("<li>" + _inline(re.sub(r"^\s*[-*] ", "", lines[i]), base) + "</li>")
                i += 1
            out.append("<ul>" + "".join(items) + "</ul>")
            continue
        elif line.strip():
            para = []
            while i < len(lines) and lines[i].strip() and not re.match(r"^(#|\||>|```|\s*[-*] )", lines[i]):
                para.append(lines[i])
                i += 1
            text = " ".join(para)
            if _IMG.fullmatch(text.strip()):
                out.append("<figure>" + _inline(text.strip(), base) + "</figure>")
            else:
                out.append("<p>" + _inline(text, base) + "</p>")
            continue
        i += 1
    body = "\n".join(out)
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{CSS}</style></head><body>\n{body}\n</body></html>\n")


def _table(rows: list[str], base: Path) -> str:
    cells = [[c.strip() for c in r.strip().strip("|").split("|")] for r in rows]
    head, body = cells[0], [r for r in cells[1:] if not all(re.fullmatch(r":?-+:?", c or "-") for c in r)]
    th = "".join(f"<th>{_inline(c, base)}</th>" for c in head)
    trs = "".join("<tr>" + "".join(f"<td>{_inline(c, base)}</td>" for c in r) + "</tr>" for r in body)
    return f"<table><thead><tr>{th}</tr></thead><tbody>{trs}</tbody></table>"
