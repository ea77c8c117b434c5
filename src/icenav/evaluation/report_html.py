"""One self-contained HTML page (no server, no network: images inline as data URIs, styles inline).

``markdown_html`` renders the small markdown subset icenav itself writes (headings, pipe tables, lists,
indented code, paragraphs), so ``metrics.md`` and ``scores.md`` appear in the report as they read.
"""

from __future__ import annotations

import base64
import html
import re

CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:0;color:#1d2733;background:#f4f6f8}
header{background:#0b3954;color:#fff;padding:18px 28px}header h1{margin:0 0 4px;font-size:1.5em}
header p{margin:2px 0;opacity:.85;font-size:.9em}
nav{background:#fff;border-bottom:1px solid #d5dbe1;padding:8px 28px;position:sticky;top:0;z-index:2}
nav a{margin-right:16px;color:#0b3954;text-decoration:none;font-size:.9em}
main{padding:10px 28px 40px;max-width:1400px}
section{background:#fff;border:1px solid #d5dbe1;border-radius:6px;padding:14px 18px;margin:16px 0}
h2{margin-top:0;color:#0b3954;font-size:1.25em}h3{font-size:1.05em;color:#0b3954}
img.fig{max-width:100%;height:auto;border:1px solid #e3e7eb}
.cards{display:flex;flex-wrap:wrap;gap:10px}
.card{background:#f4f6f8;border-radius:6px;padding:10px 14px;min-width:150px}
.card .v{font-size:1.45em;font-weight:600;color:#0b3954}.card .k{font-size:.8em;color:#566}
table{border-collapse:collapse;font-size:.85em;margin:8px 0}
td,th{border:1px solid #d5dbe1;padding:3px 8px;text-align:left;vertical-align:top}th{background:#eef2f5}
.thumbs{display:flex;flex-wrap:wrap;gap:10px}.thumb{width:170px;font-size:.75em}
.thumb img{width:170px;border:1px solid #ccc}
pre{background:#f4f6f8;padding:8px;overflow-x:auto;font-size:.8em}
.warn{color:#a33}
"""


def png_data_uri(data: bytes) -> str:
    return "data:image/png;base64," + base64.b64encode(data).decode("ascii")


def esc(v) -> str:
    return html.escape(str(v))


def table_html(header: list[str], rows: list[list]) -> str:
    h = "".join(f"<th>{esc(c)}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def _inline(text: str) -> str:
    t = esc(text)
    t = re.sub(r"`([^`]+)`", r"<code>\1</code>", t)
    return re.sub(r"\*\*([^*]+)\*\*", r"<b>\1</b>", t)


def markdown_html(md: str, shift: int = 1) -> str:
    """Headings (demoted by ``shift`` levels), pipe tables, ``- `` lists, 4-space code, paragraphs."""
    out: list[str] = []
    lines = md.split("\n")
    i = 0
    while i < len(lines):
        ln = lines[i]
        if ln.startswith("#"):
            level = min(6, len(ln) - len(ln.lstrip("#")) + shift)
            out.append(f"<h{level}>{_inline(ln.lstrip('#').strip())}</h{level}>")
        elif ln.startswith("|"):
            block = []
            while i < len(lines) and lines[i].startswith("|"):
                block.append([c.strip() for c in lines[i].strip().strip("|").split("|")])
                i += 1
            rows = [r for r in block[1:] if not all(re.fullmatch(r":?-{3,}:?", c or "---") for c in r)]
            out.append(table_html(block[0], rows))
            continue
        elif ln.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{_inline(lines[i][2:])}</li>")
                i += 1
            out.append("<ul>" + "".join(items) + "</ul>")
            continue
        elif ln.startswith("    "):
            code = []
            while i < len(lines) and lines[i].startswith("    "):
                code.append(esc(lines[i][4:]))
                i += 1
            out.append("<pre>" + "\n".join(code) + "</pre>")
            continue
        elif ln.strip():
            out.append(f"<p>{_inline(ln)}</p>")
        i += 1
    return "\n".join(out)


def page(title: str, subtitle: list[str], sections: list[tuple[str, str, str]]) -> str:
    """``sections``: (anchor, heading, inner HTML)."""
    nav = "".join(f'<a href="#{a}">{esc(h)}</a>' for a, h, _ in sections)
    body = "".join(f'<section id="{a}"><h2>{esc(h)}</h2>{inner}</section>' for a, h, inner in sections)
    sub = "".join(f"<p>{esc(s)}</p>" for s in subtitle)
    return (f"<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{esc(title)}</title>"
            f"<style>{CSS}</style></head><body><header><h1>{esc(title)}</h1>{sub}</header><nav>{nav}</nav>"
            f"<main>{body}</main></body></html>\n")
