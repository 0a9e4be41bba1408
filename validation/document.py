"""The report as data: a list of blocks written twice, as Markdown and as HTML, so the two
never disagree.

Blocks: ``("h", level, text)``, ``("p", text)``, ``("table", header, rows)``,
``("img", path, alt)``, ``("pre", text)`` and ``("fig", png_path, alt, svg)``: a figure shown as
its PNG in Markdown and inlined as its SVG in HTML (where each point carries a hover label).
"""
from __future__ import annotations

import html
import math
import re

BOLD = re.compile(r"\*\*(.+?)\*\*")       # the one inline Markdown the blocks use


def fmt(v, digits=4):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e5):
            return f"{v:.{digits - 1}e}"
        return f"{v:.{digits}g}"
    return str(v)


def to_markdown(blocks) -> str:
    out = []
    for b in blocks:
        kind = b[0]
        if kind == "h":
            out.append("#" * b[1] + " " + b[2])
        elif kind == "p":
            out.append(b[1])
        elif kind == "table":
            head, rows = b[1], b[2]
            out.append("| " + " | ".join(head) + " |")
            out.append("|" + "|".join("---" for _ in head) + "|")
            out += ["| " + " | ".join(fmt(c).replace("|", "/") for c in r) + " |" for r in rows]
        elif kind in ("img", "fig"):
            out.append(f"![{b[2]}]({b[1]})")
        elif kind == "pre":
            out.append("```\n" + b[1] + "\n```")
        out.append("")
    return "\n".join(out)


def to_html(blocks, title="shellnoise validation") -> str:
    e = html.escape
    out = [f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title>",
           "<style>body{font-family:sans-serif;max-width:1400px;margin:auto;padding:1em}"
           "table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #bbb;"
           "padding:2px 6px;text-align:right}th{background:#eee}img{max-width:100%}"
           "svg{max-width:100%;height:auto}pre{background:#f4f4f4;padding:.5em}"
           "</style></head><body>"]
    for b in blocks:
        kind = b[0]
        if kind == "h":
            out.append(f"<h{b[1]}>{e(b[2])}</h{b[1]}>")
        elif kind == "p":
            out.append("<p>" + BOLD.sub(r"<b>\1</b>", e(b[1])) + "</p>")
        elif kind == "table":
            out.append("<table><tr>" + "".join(f"<th>{e(h)}</th>" for h in b[1]) + "</tr>")
            out += ["<tr>" + "".join(f"<td>{e(fmt(c))}</td>" for c in r) + "</tr>" for r in b[2]]
            out.append("</table>")
        elif kind == "img" or (kind == "fig" and not b[3]):
            out.append(f"<p><img src='{e(b[1])}' alt='{e(b[2])}'></p>")
        elif kind == "fig":
            out.append(f"<figure>{b[3]}<figcaption>{e(b[2])} (hover a point for its "
                       "settings)</figcaption></figure>")
        elif kind == "pre":
            out.append(f"<pre>{e(b[1])}</pre>")
    out.append("</body></html>")
    return "\n".join(out)
