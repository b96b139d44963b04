"""Sweep configs: every wrong field or value fails before any run with file:line: field, exit code 2;
valid configs expand into the expected runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from bsi_icp.errors import ConfigError
from bsi_icp.sweep import config as cfgmod
from bsi_icp.sweep.plan import plan, series_of
from bsi_icp.sweep.surface import write_surface

from test_sweep_kill import make_dataset, sphere

GOOD = """name: t
output: out
time_limit: 60
dataset:
  folder: data
  pattern: "*.off"
  pairs: {pairs}
  ground_truth: same-connectivity
methods:
  - name: snap
    grid:
      alpha: [0.5, 1.0]
  - name: bsi
    kind: bsi
    params: {{k_max: 2.5, cage_tets: 300}}
    grid:
      delta: [0.1, 0.2, 0.3]
"""


@pytest.fixture
def ds(tmp_path):
    make_dataset(tmp_path / "data", names=("a10", "a13", "j01", "j02", "x03"))
    return tmp_path


def write(tmp: Path, text: str) -> Path:
    p = tmp / "sweep.yaml"
    p.write_text(text)
    return p


def line_of(text: str, needle: str, nth: int = 0) -> int:
    hits = [i + 1 for i, ln in enumerate(text.splitlines()) if needle in ln]
    return hits[nth]


def fails(tmp: Path, text: str, field: str, line: int, *words):
    path = write(tmp, text)
    with pytest.raises(ConfigError) as e:
        cfgmod.load(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}:{line}: {field}: "), msg
    for w in words:
        assert w in msg, msg
    return msg


def test_valid_config_expands_pairs_methods_grid(ds):
    cfg = cfgmod.load(write(ds, GOOD.format(pairs="within-series")))
    runs = plan(cfg)
    pairs = sorted({r.pair for r in runs})
    # series a: a10, a13; j: j01, j02; x03 alone -> 4 ordered pairs
    assert pairs == ["a10->a13", "a13->a10", "j01->j02", "j02->j01"]
    assert len(runs) == 4 * (2 + 3)
    assert {tuple(sorted(r.params.items())) for r in runs if r.method == "bsi"} == {
        (("cage_tets", 300), ("delta", d), ("k_max", 2.5)) for d in (0.1, 0.2, 0.3)}
    assert all(r.ground_truth == "same-connectivity" for r in runs)   # generated meshes share faces
    assert len({r.run_key for r in runs}) == len(runs)
    assert len({r.out_rel for r in runs}) == len(runs)
    # the same config gives the same keys (restarts find their runs)
    assert [r.run_key for r in plan(cfgmod.load(ds / "sweep.yaml"))] == [r.run_key for r in runs]
    all_pairs = plan(cfgmod.load(write(ds, GOOD.format(pairs="all"))))
    assert len({r.pair for r in all_pairs}) == 5 * 4


def test_ground_truth_only_where_connectivity_is_shared(ds):
    V, F = sphere(2)
    write_surface(ds / "data" / "a99.off", V, F)     # another connectivity in series a
    runs = plan(cfgmod.load(write(ds, GOOD.format(pairs="within-series"))))
    gt = {r.pair: r.ground_truth for r in runs}
    assert gt["a10->a13"] == "same-connectivity"
    assert gt["a10->a99"] is None and gt["a99->a13"] is None


def test_series_of():
    assert [series_of(s) for s in ("a10", "j02", "x03", "ab1c", "17")] == ["a", "j", "x", "ab", ""]


def test_unknown_method(ds):
    text = GOOD.format(pairs="all").replace("kind: bsi", "kind: bsii")
    fails(ds, text, "methods[1].kind", line_of(text, "kind: bsii"), "unknown method 'bsii'", "baseline")
    text = GOOD.format(pairs="all").replace("- name: snap", "- name: snapp")
    fails(ds, text, "methods[0].name", line_of(text, "name: snapp"), "unknown method 'snapp'")


def test_missing_dataset_folder(ds):
    text = GOOD.format(pairs="all").replace("folder: data", "folder: nowhere")
    fails(ds, text, "dataset.folder", line_of(text, "folder: nowhere"), "does not exist", "nowhere")


def test_grid_value_of_wrong_type(ds):
    text = GOOD.format(pairs="all").replace("delta: [0.1, 0.2, 0.3]", "delta: [0.1, fast, 0.3]")
    fails(ds, text, "methods[1].grid.delta[1]", line_of(text, "delta: [0.1, fast"), "valid number", "'fast'")
    text = GOOD.format(pairs="all").replace("cage_tets: 300", "cage_tets: 300.5")
    fails(ds, text, "methods[1].params.cage_tets", line_of(text, "cage_tets: 300.5"), "integer")
    # a block-style list: the line of the offending item itself
    text = GOOD.format(pairs="all").replace("alpha: [0.5, 1.0]", "alpha:\n        - 0.5\n        - true")
    fails(ds, text, "methods[0].grid.alpha[1]", line_of(text, "- true"), "valid number")


def test_other_field_errors(ds):
    base = GOOD.format(pairs="all")
    text = base.replace("time_limit: 60", "time_limit: 60\nworkres: 3")
    fails(ds, text, "workres", line_of(text, "workres"), "unknown field")
    text = base.replace("k_max: 2.5", "k_maxx: 2.5")
    fails(ds, text, "methods[1].params.k_maxx", line_of(text, "k_maxx"), "unknown parameter", "k_max")
    text = base.replace("delta: [0.1, 0.2, 0.3]", "delta: [0.1, 0.2, 0.3]\n      gamma: [1]")
    fails(ds, text, "methods[1].grid.gamma", line_of(text, "gamma: [1]"), "unknown parameter")
    text = base.replace("k_max: 2.5", "k_max: 0.5")
    fails(ds, text, "methods[1].params.k_max", line_of(text, "k_max: 0.5"), "greater than 1")
    text = base.replace("pairs: all", "pairs: some")
    fails(ds, text, "dataset.pairs", line_of(text, "pairs: some"))
    text = base.replace("time_limit: 60", "time_limit: -1")
    fails(ds, text, "time_limit", line_of(text, "time_limit"), "greater than 0")
    text = base.replace("- name: bsi", "- name: snap")
    fails(ds, text, "methods", line_of(text, "methods:"), "used twice")
    text = base.replace("pattern: \"*.off\"", "pattern: \"*.ply\"")
    fails(ds, text, "dataset.pattern", line_of(text, "pattern:"), "fewer than 2 meshes")
    text = base.replace("name: t\n", "")
    fails(ds, text, "name", 1, "required")
    text = base.replace("    grid:\n      alpha", "    params: {alpha: 0.5}\n    grid:\n      alpha", 1)
    fails(ds, text, "methods[0].grid.alpha", line_of(text, "alpha: [0.5"), "also in params")
    text = base.replace("  - name: snap\n", "  - name: snap\n    grid: {sleep: [1, 2]}\n", 1)
    fails(ds, text, "methods[0].grid", line_of(text, "grid:", 1), "key given twice")


def test_explicit_pairs(ds):
    text = GOOD.format(pairs="\n    - {source: a10.off, target: j01.off}\n    - {source: j02.off, target: nope.off}")
    fails(ds, text, "dataset.pairs[1].target", line_of(text, "nope.off"), "does not exist")
    text = GOOD.format(pairs="\n    - {source: a10.off, target: j01.off, landmarks: lm.txt}")
    (ds / "data" / "lm.txt").write_text("0 0\n1 1\n")
    runs = plan(cfgmod.load(write(ds, text)))
    assert {r.pair for r in runs} == {"a10->j01"} and runs[0].landmarks == str((ds / "data" / "lm.txt").resolve())


def test_yaml_syntax_error(ds):
    text = GOOD.format(pairs="all").replace("delta: [0.1, 0.2, 0.3]", "delta: [0.1, 0.2: 0.3")
    path = write(ds, text)
    with pytest.raises(ConfigError, match=rf"^{path}:\d+: invalid YAML"):
        cfgmod.load(path)


def test_cli_exits_2_before_any_run(ds):
    text = GOOD.format(pairs="all").replace("delta: [0.1, 0.2, 0.3]", "delta: [0.1, \"x\"]")
    path = write(ds, text)
    p = subprocess.run([sys.executable, "-m", "bsi_icp.commands.sweep", "sweep", str(path)], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().splitlines()[-1].startswith(f"error: {path}:{line_of(text, 'delta:')}: methods[1].grid.delta[1]")
    assert "Traceback" not in p.stderr
    assert not (ds / "out").exists()      # nothing was started or created


@pytest.mark.parametrize("args", [["sweep", "{cfg}", "-o", "{bad}/out"], ["results", "{db}", "--csv", "{bad}/r.csv"],
                                  ["report", "{db}", "-o", "{bad}/r.html"]])
def test_cli_unwritable_output_exits_2_before_any_work(ds, args):
    """An output under a file is refused in one line before the sweep, export or report starts."""
    path = write(ds, GOOD.format(pairs="all"))
    (ds / "file").write_text("x")
    argv = [a.format(cfg=path, bad=ds / "file", db=ds / "none.sqlite") for a in args]
    p = subprocess.run([sys.executable, "-m", "bsi_icp.commands.sweep", *argv], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2, p.stderr
    last = p.stderr.strip().splitlines()
    assert len(last) == 1 and "Traceback" not in p.stderr
    assert last[0].startswith("error: ") and "file is a file, not a folder" in last[0], last[0]
    assert not (ds / "out").exists()
