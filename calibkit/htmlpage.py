"""HTML building blocks for calibkit's self-contained pages (the calibration report,
the SLAM pages, the demo): the style sheet, escaping, number formatting, tables,
linked images and the page skeleton. Every function returns an HTML string; text is
escaped unless given as ("raw", html). No script, no web font: pages open from file://.
"""

import html
import math

CSS = """
body{font:15px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,Helvetica,Arial,sans-serif;color:#1d232a;
 max-width:1180px;margin:0 auto;padding:14px 22px 60px;background:#fff}
h1{font-size:1.6em;margin:.3em 0 .1em} h2{font-size:1.22em;margin:1.7em 0 .4em;padding-top:.4em;
 border-top:1px solid #d9dee3} h3{font-size:1.02em;margin:1.1em 0 .3em}
.meta{color:#4a5561;font-size:.92em} code{font:13px ui-monospace,Menlo,Consolas,monospace;background:#f2f4f6;
 padding:1px 4px;border-radius:3px;word-break:break-all}
table{border-collapse:collapse;margin:.4em 0 .8em;font-size:.9em} th,td{border:1px solid #d0d6dc;padding:3px 8px}
th{background:#eef1f4;text-align:left} td.num{text-align:right;font-variant-numeric:tabular-nums}
tr:nth-child(even) td{background:#fafbfc} tr.worst td{background:#fff3e0}
img{max-width:100%;height:auto;border:1px solid #e3e7eb;margin:.3em 0}
nav{font-size:.9em;background:#f6f8fa;padding:6px 12px;border-radius:4px} nav a{margin-right:12px;white-space:nowrap}
.note{background:#fff8e1;border-left:4px solid #f0b400;padding:6px 12px;margin:.6em 0}
.bad{color:#b00020;font-weight:600} .good{color:#1b7a2f;font-weight:600}
ul{margin:.3em 0 .6em}
"""


def escape(x) -> str:
    """str(x) with &, <, >, " and ' escaped."""
    return html.escape(str(x), quote=True)


def num(v, fmt=".3f", none="—") -> str:
    """v formatted with fmt; `none` for None, non-numbers and NaN/infinity."""
    try:
        v = float(v)
    except (TypeError, ValueError):
        return none
    return none if not math.isfinite(v) else format(v, fmt)


def table(headers, rows, num_cols=(), row_class=None, table_id=None) -> str:
    """HTML table; num_cols are right-aligned; cells are escaped unless given as ('raw', html).
    row_class : optional callable(row index) -> CSS class or None. No header row if all are empty."""
    head = ("<thead><tr>" + "".join(f"<th>{escape(h)}</th>" for h in headers) + "</tr></thead>"
            if any(headers) else "")
    out = [f'<table{f" id={chr(34)}{table_id}{chr(34)}" if table_id else ""}>{head}<tbody>']
    for k, r in enumerate(rows):
        cls = row_class(k) if row_class else None
        cells = []
        for j, c in enumerate(r):
            txt = c[1] if isinstance(c, tuple) and c[0] == "raw" else escape(c)
            cells.append(f'<td class="num">{txt}</td>' if j in num_cols else f"<td>{txt}</td>")
        out.append(f'<tr{f" class={chr(34)}{cls}{chr(34)}" if cls else ""}>' + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def img(name, alt) -> str:
    """An image by relative path, linked to itself (a click opens it full size)."""
    return f'<a href="{escape(name)}"><img src="{escape(name)}" alt="{escape(alt)}"></a>'


def document(title, meta_html, sections, generator=None) -> str:
    """A whole page: <head> with CSS, <h1> title, the meta line (HTML), a nav bar and one
    <section id=...> per (id, heading, body_html) in `sections`."""
    nav = " ".join(f'<a href="#{sid}">{escape(h)}</a>' for sid, h, _ in sections)
    parts = ["<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">",
             '<meta name="viewport" content="width=device-width, initial-scale=1">']
    if generator:
        parts.append(f'<meta name="generator" content="{escape(generator)}">')
    parts += [f"<title>{escape(title)}</title><style>{CSS}</style></head><body>",
              f"<header><h1>{escape(title)}</h1>", f'<p class="meta">{meta_html}</p></header>',
              f"<nav>{nav}</nav>"]
    for sid, heading, body in sections:
        parts.append(f'<section id="{sid}"><h2>{escape(heading)}</h2>\n{body}\n</section>')
    parts.append("</body></html>\n")
    return "\n".join(parts)
