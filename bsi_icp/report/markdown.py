"""The report as Markdown: pipe tables, images written as PNG files into ``<stem>_files/``
beside the document and linked relatively (Markdown viewers rarely show data URIs).
Table cells escape ``|``, backslashes and line breaks; text escapes Markdown's inline markup.
"""

from __future__ import annotations

import re
from pathlib import Path

from bsi_icp.report.html import fmt
from bsi_icp.report.sections import Image, Section, Table, Text

_MD_SPECIAL = re.compile(r"([\\`*_{}\[\]<>#|])")


def escape(s: str) -> str:
    return _MD_SPECIAL.sub(r"\\\1", str(s)).replace("\n", " ")


def table(t: Table) -> str:
    lines = ["| " + " | ".join(escape(h) for h in t.header) + " |",
             "|" + "|".join("---" for _ in t.header) + "|"]
    lines += ["| " + " | ".join(escape(fmt(v)) for v in r) + " |" for r in t.rows]
    return "\n".join(lines)


def render(title: str, sections: list[Section], assets: Path, assets_rel: str) -> str:
    """Markdown text; images are written into ``assets`` and linked as ``assets_rel/NAME.png``."""
    out = [f"# {escape(title)}", ""]
    for s in sections:
        out += [f"## {escape(s.title)}", ""]
        for b in s.blocks:
            if isinstance(b, Text):
                out += [escape(b.text), ""]
            elif isinstance(b, Image):
                assets.mkdir(parents=True, exist_ok=True)
                (assets / f"{b.name}.png").write_bytes(b.png)
                out += [f"![{escape(b.caption)}]({assets_rel}/{b.name}.png)", ""]
            elif isinstance(b, Table):
                out += [table(b), ""]
    return "\n".join(out)


def write(path: str | Path, title: str, sections: list[Section]) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    assets = path.with_name(path.stem + "_files")
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(render(title, sections, assets, assets.name), encoding="utf-8")
    tmp.replace(path)
    return path
