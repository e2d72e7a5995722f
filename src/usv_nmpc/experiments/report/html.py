"""Turn the study's report.md into one self-contained HTML file (figures embedded as data URIs).

Markdown is read by the `markdown` package (tables and fenced-code extensions); a tree
processor swaps each local image path for its bytes, so the file can be mailed or archived alone.
"""
from __future__ import annotations

import base64
import html
import mimetypes
from pathlib import Path

import markdown
from markdown.extensions import Extension
from markdown.treeprocessors import Treeprocessor

CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}
table{border-collapse:collapse;margin:1em 0;font-size:.92em}th,td{border:1px solid #ccc;padding:.3em .6em;
text-align:right}th{background:#f3f3f3}td:first-child,th:first-child{text-align:left}
img{max-width:100%;border:1px solid #eee;margin:.5em 0}
blockquote{border-left:4px solid #e0a000;background:#fff8e0;margin:1em 0;padding:.5em 1em}
code{background:#f4f4f4;padding:0 .2em}h2{border-bottom:1px solid #ddd;padding-bottom:.2em;margin-top:2em}
"""


def data_uri(src: str, base: Path) -> str:
    """A local image file as a data: URI; anything else (missing, remote) is left as it is."""
    if "://" in src or src.startswith("data:"):
        return src
    path = Path(src) if Path(src).is_absolute() else Path(base) / src
    if not path.is_file():
        return src
    mime = mimetypes.guess_type(path.name)[0] or "image/png"
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode()}"


class _EmbedImages(Treeprocessor):
    def __init__(self, md, base: Path):
        super().__init__(md)
        self.base = base

    def run(self, root):
        for img in root.iter("img"):
            img.set("src", data_uri(img.get("src", ""), self.base))


class _EmbedImagesExtension(Extension):
    def __init__(self, base: Path):
        super().__init__()
        self.base = Path(base)

    def extendMarkdown(self, md):  # noqa: N802  (markdown's API)
        md.treeprocessors.register(_EmbedImages(md, self.base), "embed_images", 15)  # after "inline" (20)


def markdown_to_html(md: str, base: Path, title: str = "usv-nmpc report") -> str:
    """The whole HTML page for report text `md`, images resolved relative to `base`."""
    body = markdown.markdown(md, extensions=["tables", "fenced_code", _EmbedImagesExtension(base)])
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{CSS}</style></head><body>\n{body}\n</body></html>\n")
