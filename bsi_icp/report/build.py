"""``write_report(db, output)``: a sweep's store to an HTML (default) or Markdown report."""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

from bsi_icp.errors import ConfigError
from bsi_icp.report import data as _data
from bsi_icp.report import html, markdown, sections


def write_report(db: str | Path, output: str | Path, fmt: str = "html", pair: Optional[str] = None,
                 compare: Optional[Sequence[str]] = None, render_pairs: Optional[Sequence[str]] = None,
                 max_renders: int = 2, fit_key: str = "fit_rms") -> Path:
    """Build the report of the store ``db`` (file or sweep folder) into ``output``; returns its path.

    ``pair`` / ``compare`` choose the distortion-distribution pair and the two methods
    (default: the first pair where bsi and baseline both finished); ``render_pairs`` the
    pairs to render (default: the first ``max_renders`` with finished runs).
    """
    if fmt not in ("html", "md"):
        raise ConfigError(f"--format: expected html or md, got {fmt!r}")
    d = _data.load(db)
    if pair is not None and pair not in d.pairs:
        raise ConfigError(f"--pair: no pair {pair!r} in {db}; pairs look like {d.pairs[0] if d.pairs else 'a->b'}")
    for m in compare or ():
        if m not in d.methods:
            raise ConfigError(f"--compare: no method {m!r} in {db}; methods: {', '.join(d.methods)}")
    secs = sections.build(d, pair=pair, compare=compare, render_pairs=render_pairs, max_renders=max_renders,
                          fit_key=fit_key)
    title = f"bsi-icp sweep report: {d.name}"
    return (html if fmt == "html" else markdown).write(output, title, secs)
