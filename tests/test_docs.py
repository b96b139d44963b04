"""The docs and the code's comments stay reference: no work narration, no temporary paths, no
citation of a file outside the repository, and every docs page the code or the docs cite exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _text_files():
    for top in ("bsi_icp", "docs", "scripts"):
        for p in sorted((ROOT / top).rglob("*")):
            if p.is_file() and p.suffix in (".py", ".md", ".sh", ".yaml", ".txt") and "__pycache__" not in p.parts:
                yield p
    yield ROOT / "README.md"


def test_no_session_narration_or_temporary_paths():
    bad = []
    for p in _text_files():
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
            low = line.lower().replace("start_new_session", "")
            if "session" in low or "/tmp/" in low:
                bad.append(f"{p.relative_to(ROOT)}:{n}: {line.strip()[:80]}")
    assert not bad, "narration or temporary paths:\n" + "\n".join(bad)


def test_no_citation_outside_the_repository():
    bad = []
    for p in _text_files():
        for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
            if "design.md" in line or "shared/docs" in line:
                bad.append(f"{p.relative_to(ROOT)}:{n}: {line.strip()[:80]}")
    assert not bad, "citations of files outside the repository:\n" + "\n".join(bad)


def test_cited_docs_pages_exist():
    missing = []
    for p in _text_files():
        for page in set(re.findall(r"docs/([A-Za-z0-9_]+\.md)", p.read_text(encoding="utf-8"))):
            if not (ROOT / "docs" / page).is_file():
                missing.append(f"{p.relative_to(ROOT)} cites docs/{page}")
    assert not missing, "\n".join(missing)


def test_solver_page_is_a_reference_not_a_log():
    assert len((ROOT / "docs" / "solver.md").read_text(encoding="utf-8").splitlines()) <= 300
