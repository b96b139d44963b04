"""One self-contained HTML file: images embedded as base64 data URIs, inline CSS and a few
lines of inline JavaScript for sortable tables; no network resource, so it renders offline.
Every text value is escaped with :func:`html.escape`.
"""

from __future__ import annotations

import base64
import html
import math
from pathlib import Path

from bsi_icp.report.sections import Image, Section, Table, Text

CSS = """
body{font-family:-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:1.5em 2em;color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;font-size:12px;margin:.6em 0}
th,td{border:1px solid #ddd;padding:2px 6px;text-align:right;white-space:nowrap}
td.t,th.t{text-align:left}th{background:#f3f3f3;position:sticky;top:0}
table.sortable th{cursor:pointer}table.sortable th:hover{background:#e4e4ff}
tr:nth-child(even){background:#fafafa}.wrap{max-height:70vh;overflow:auto}
img{max-width:100%;border:1px solid #eee}figure{margin:.8em 0}figcaption{font-size:12px;color:#555}
td.bad{color:#b00}td.w{white-space:normal;min-width:12em;max-width:48em}
"""

# sorts on data-v (numeric when every value parses) and flips the direction on a second click
JS = """
document.querySelectorAll('table.sortable').forEach(function(t){
  t.querySelectorAll('th').forEach(function(th,i){
    th.addEventListener('click',function(){
      var b=t.tBodies[0],rows=Array.prototype.slice.call(b.rows),asc=th.dataset.asc!=='1';
      t.querySelectorAll('th').forEach(function(h){h.dataset.asc=''});th.dataset.asc=asc?'1':'0';
      var key=function(r){var c=r.cells[i];return c?(c.dataset.v!==undefined?c.dataset.v:c.textContent):''};
      var num=rows.every(function(r){var k=key(r);return k===''||!isNaN(parseFloat(k))});
      rows.sort(function(a,c){var x=key(a),y=key(c);
        if(num){x=x===''?Infinity:parseFloat(x);y=y===''?Infinity:parseFloat(y);return asc?x-y:y-x}
        return asc?x.localeCompare(y):y.localeCompare(x)});
      rows.forEach(function(r){b.appendChild(r)});
    });
  });
});
"""


def fmt(v) -> str:
    """Display text of a table value: 4 significant digits for floats, ints as they are."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return ""
        if math.isinf(v):
            return "∞" if v > 0 else "-∞"
        return f"{v:.4g}"
    return str(v)


def _sort_value(v) -> str:
    if isinstance(v, bool) or v is None:
        return ""
    if isinstance(v, (int, float)):
        if isinstance(v, float) and math.isnan(v):
            return ""
        return "1e308" if v == math.inf else ("-1e308" if v == -math.inf else repr(v))
    return str(v)


def table(t: Table) -> str:
    cls = (' class="sortable"' if t.sortable else "") + (f' id="{html.escape(t.id)}"' if t.id else "")
    num_cols = [all(isinstance(r[i], (int, float)) or r[i] is None for r in t.rows) if t.rows else False
                for i in range(len(t.header))]
    head = "".join(f'<th class="{"" if n else "t"}">{html.escape(h)}</th>' for h, n in zip(t.header, num_cols))
    body = []
    for r in t.rows:
        cells = []
        for j, (v, n) in enumerate(zip(r, num_cols)):
            c = ([] if n else ["t"]) + (["w"] if j in t.wrap else [])
            if isinstance(v, str) and v in ("error", "timeout"):
                c.append("bad")
            attr = f' class="{" ".join(c)}"' if c else ""
            sv = _sort_value(v)
            dv = f' data-v="{html.escape(sv)}"' if isinstance(v, (int, float)) and not isinstance(v, bool) else ""
            cells.append(f"<td{attr}{dv}>{html.escape(fmt(v))}</td>")
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f'<div class="wrap"><table{cls}><thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table></div>'


def block(b) -> str:
    if isinstance(b, Text):
        return f"<p>{html.escape(b.text)}</p>"
    if isinstance(b, Image):
        data = base64.b64encode(b.png).decode("ascii")
        cap = html.escape(b.caption)
        return f'<figure><img alt="{cap}" src="data:image/png;base64,{data}"><figcaption>{cap}</figcaption></figure>'
    if isinstance(b, Table):
        return table(b)
    raise TypeError(type(b))


def render(title: str, sections: list[Section]) -> str:
    """The report as one HTML string."""
    parts = [f"<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>",
             f"<style>{CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    toc = "".join(f'<li><a href="#s{i}">{html.escape(s.title)}</a></li>' for i, s in enumerate(sections))
    parts.append(f"<ul>{toc}</ul>")
    for i, s in enumerate(sections):
        parts.append(f'<h2 id="s{i}">{html.escape(s.title)}</h2>')
        parts.extend(block(b) for b in s.blocks)
    parts.append(f"<script>{JS}</script></body></html>")
    return "\n".join(parts)


def write(path: str | Path, title: str, sections: list[Section]) -> Path:
    """Write the HTML report atomically (temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(render(title, sections), encoding="utf-8")
    tmp.replace(path)
    return path
