"""Fuzz every command with broken inputs (hypothesis): binary noise, truncated and mutated files,
NaN, huge and tiny values, wrong types. Each must end with exit code 2 and one line
``error: …`` on stderr, never a traceback. The CLI runs in-process (``main(argv)``); the work a
valid input would start (alignment, solver, sweep) is replaced by a marker, so an input that
happens to be valid ends there quickly and counts as accepted. A few subprocess runs check the
real entry point. 9 strategies × 25 examples + 5 = 230 generated cases per run."""

import collections
import contextlib
import io
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from bsi_icp.cli import main
from bsi_icp.mesh.io import save_surface
from bsi_icp.mesh.shapes import icosphere

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = 25
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture,
                                       HealthCheck.filter_too_much, HealthCheck.data_too_large])


class Reached(Exception):
    """A valid input got as far as the work."""


@pytest.fixture(autouse=True)
def no_work(monkeypatch):
    import bsi_icp.registration.align as align
    import bsi_icp.registration.demo as demo
    import bsi_icp.rotations as rotations
    import bsi_icp.sv.problem as problem
    import bsi_icp.sweep.runner as runner

    def reached(*a, **k):
        raise Reached

    for owner, name in ((align, "align"), (problem, "build"), (runner, "run_sweep"), (demo, "run_demo"),
                        (rotations, "karcher_mean")):
        monkeypatch.setattr(owner, name, reached)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("valid")
    V, F = icosphere(1)
    out = {}
    for ext in ("ply", "obj", "off", "stl"):
        out[ext] = save_surface(d / f"good.{ext}", V, F).read_bytes()
    save_surface(d / "good.ply", V, F)
    out["good"] = d / "good.ply"
    out["deform"] = (ROOT / "configs" / "paper" / "fig2_a_arap.yaml").read_text()
    (d / "teeth").mkdir()   # a dataset for the sweep config: two meshes of one series
    for name in ("a1.off", "a2.off"):
        save_surface(d / "teeth" / name, V, F)
    out["sweep"] = (ROOT / "configs" / "sweeps" / "teeth.yaml").read_text().replace(
        "../../../shared/data/teeth", str(d / "teeth"))
    return out


def call(argv):
    """(exit code, stderr lines) of ``bsi-icp argv``; None where a valid input reached the work."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            main([str(a) for a in argv])
            code = 0
        except SystemExit as exc:
            code = exc.code
        except Reached:
            return None
    return code, [ln for ln in err.getvalue().splitlines() if ln.strip()]


OUTCOMES = collections.Counter()   # "error" (exit 2, one line) or "valid" (reached the work)


def check(argv):
    got = call(argv)
    if got is None:
        OUTCOMES["valid"] += 1
        return
    code, lines = got
    text = "\n".join(lines)
    assert "Traceback" not in text, text
    assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (argv, code, text)
    OUTCOMES["error"] += 1


def _write(data: bytes | str, suffix: str) -> Path:
    fd, name = tempfile.mkstemp(suffix=suffix, dir=_write.dir)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data.encode("utf-8", "surrogatepass") if isinstance(data, str) else data)
    return Path(name)


@pytest.fixture(autouse=True)
def scratch(tmp_path):
    _write.dir = tmp_path
    return tmp_path


ODD = st.sampled_from(["nan", "-nan", "inf", "-inf", "1e309", "-1e309", "1e300", "1e-320", "0", "-1", "-0",
                       "99999999999999999999", "abc", "", "true", "null", "[]", "{}", "0x10", "1,5", "\x00", "é"])
NOISE = st.binary(min_size=0, max_size=3000)
OPTIONS = ["--seed", "--k-max", "--iterations", "--cage-tets", "--method", "--align", "--cage", "--solver",
           "--ground-truth"]


def mutate(text: str, data) -> str:
    """Replace one to three whitespace-separated tokens of ``text`` with odd values."""
    tok = text.split(" ")
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(tok) - 1))
        tok[i] = data.draw(ODD)
    return " ".join(tok)


def broken_mesh(files, data, ext):
    good = files[ext]
    how = data.draw(st.sampled_from(["noise", "truncated", "mutated"] if ext != "stl" else ["noise", "truncated"]))
    if how == "noise":
        return data.draw(NOISE)
    if how == "truncated":
        return good[:data.draw(st.integers(0, len(good) - 1))]
    return mutate(good.decode("latin-1"), data).encode("latin-1", "replace")


@FUZZ
@given(data=st.data(), ext=st.sampled_from(["ply", "obj", "off", "stl"]), role=st.sampled_from(["source", "target"]))
def test_register_broken_meshes(files, scratch, data, ext, role):
    bad = _write(broken_mesh(files, data, ext), f".{ext}")
    pair = [bad, files["good"]] if role == "source" else [files["good"], bad]
    check(["register", *pair, "-o", scratch / "out", "-q"])


@FUZZ
@given(data=st.data())
def test_register_broken_configs(files, scratch, data):
    from bsi_icp.registration.config import RegistrationConfig

    fields = list(RegistrationConfig.model_fields)
    kind = data.draw(st.sampled_from(["noise", "yaml"]))
    if kind == "noise":
        text = data.draw(NOISE)
    else:
        value = data.draw(st.one_of(ODD, st.booleans().map(str).map(str.lower), st.integers(-10**12, 10**12).map(str),
                                    st.floats(allow_nan=True, allow_infinity=True).map(repr),
                                    st.just("[1, 2]"), st.just("{a: 1}"), st.just('"2"')))
        key = data.draw(st.sampled_from(fields + ["bogus"]))
        text = f"{key}: {value}\n" + (f"{key}: 1\n" if data.draw(st.booleans()) else "")
    check(["register", files["good"], files["good"], "--config", _write(text, ".yaml"), "-o", scratch / "out", "-q"])


@FUZZ
@given(data=st.data())
def test_register_broken_landmarks(files, scratch, data):
    kind = data.draw(st.sampled_from(["noise", "rows"]))
    if kind == "noise":
        text = data.draw(NOISE)
    else:
        cell = st.one_of(ODD, st.integers(-10**6, 10**6).map(str), st.floats().map(repr))
        rows = data.draw(st.lists(st.lists(cell, min_size=0, max_size=5), min_size=0, max_size=6))
        text = "\n".join(" ".join(r) for r in rows)
    check(["register", files["good"], files["good"], "--landmarks", _write(text, ".txt"), "-o", scratch / "out", "-q"])


@FUZZ
@given(opt=st.sampled_from(OPTIONS), value=st.one_of(ODD, st.integers(-10**20, 10**20).map(str), st.text(max_size=8)))
def test_register_wrong_option_values(files, scratch, opt, value):
    if value.startswith("-") and not value.lstrip("-").replace(".", "").isdigit():
        value = "x" + value   # not an option name
    check(["register", files["good"], files["good"], opt, value, "-o", scratch / "out", "-q"])


@FUZZ
@given(data=st.data())
def test_deform_broken_configs(files, scratch, data):
    text = data.draw(NOISE) if data.draw(st.booleans()) else mutate(files["deform"], data)
    check(["deform", _write(text, ".yaml"), "-o", scratch / "out", "-q"])


@FUZZ
@given(data=st.data())
def test_sweep_broken_configs(files, scratch, data):
    text = data.draw(NOISE) if data.draw(st.booleans()) else mutate(files["sweep"], data)
    check(["sweep", _write(text, ".yaml"), "-o", scratch / "out", "-q"])


@FUZZ
@given(data=st.data(), command=st.sampled_from(["results", "report"]))
def test_results_and_report_broken_stores(scratch, data, command):
    store = _write(data.draw(NOISE), data.draw(st.sampled_from([".sqlite", ".db", ""])))
    args = [command, store]
    if command == "results" and data.draw(st.booleans()):
        args += ["--status", data.draw(st.one_of(ODD, st.text(max_size=6)).filter(lambda s: not s.startswith("-")))]
    if command == "report":
        args += ["-o", scratch / "r.html"]
    check(args)


@FUZZ
@given(data=st.data())
def test_rotations_mean_broken_files(scratch, data):
    kind = data.draw(st.sampled_from(["noise", "csv", "json"]))
    num = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), ODD,
                    st.sampled_from(["1e300", "-1e300", "1e-300", "5e-324"]))
    if kind == "noise":
        text, suffix = data.draw(NOISE), ".csv"
    elif kind == "csv":
        header = data.draw(st.sampled_from(["qw,qx,qy,qz", "w,x,y,z,weight", "", "ax,ay,az,angle", "foo"]))
        rows = data.draw(st.lists(st.lists(num, min_size=1, max_size=5), min_size=0, max_size=4))
        text, suffix = "\n".join([header] + [",".join(r) for r in rows]), ".csv"
    else:
        rows = data.draw(st.lists(st.lists(num, min_size=0, max_size=5), min_size=0, max_size=4))
        text, suffix = "[" + ", ".join("{\"quaternion\": [" + ", ".join(r) + "]}" for r in rows) + "]", ".json"
    check(["rotations", "mean", _write(text, suffix)])


@FUZZ
@given(data=st.data())
def test_demo_and_rotations_options(scratch, data):
    which = data.draw(st.sampled_from(["demo", "grid", "figures"]))
    value = data.draw(st.one_of(ODD, st.integers(-10**20, -1).map(str), st.text(max_size=6)))
    if value.startswith("-") and not value.lstrip("-").isdigit():
        value = "x" + value
    if which == "demo":
        args = ["demo", "--seed", value, "-o", scratch / "out", "-q"]
    elif which == "grid":
        args = ["rotations", "grid", data.draw(st.sampled_from(["--size", "-n"])), value, "-o", scratch / "g.png"]
    else:
        args = ["rotations", "figures", "--seed", value, "-o", scratch / "figs"]
    check(args)


def test_case_count():
    """The generated cases of one run (at least 200), most of them refused inputs (run after the
    fuzzers, which pytest runs in file order)."""
    fuzzers = [v for k, v in globals().items() if k.startswith("test_") and hasattr(v, "hypothesis")]
    assert len(fuzzers) * EXAMPLES + len(SUBPROCESS) >= 200
    if sum(OUTCOMES.values()) < len(fuzzers) * EXAMPLES:
        pytest.skip("run with the fuzz tests above to count their outcomes")
    assert OUTCOMES["error"] >= 200, OUTCOMES


SUBPROCESS = {
    "noise mesh": lambda d: ["register", _noise(d / "n.ply"), _noise(d / "m.obj"), "-o", d / "o"],
    "binary deform config": lambda d: ["deform", _noise(d / "c.yaml"), "-o", d / "o"],
    "huge rotations": lambda d: ["rotations", "mean", _text(d / "r.csv", "qw,qx,qy,qz\n1,1e300,1e300,1e300\n0,0,0,1e-320\n")],
    "seed -5": lambda d: ["demo", "--seed", "-5", "-o", d / "o"],
    "bad option": lambda d: ["register", "a.ply", "b.ply", "--k-max", "one"],
}


def _noise(p):
    p.write_bytes(np.random.default_rng(len(str(p))).bytes(1500))
    return p


def _text(p, t):
    p.write_text(t)
    return p


@pytest.mark.parametrize("case", list(SUBPROCESS))
def test_real_entry_point(case, tmp_path):
    argv = [str(a) for a in SUBPROCESS[case](tmp_path)]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    r = subprocess.run([sys.executable, "-m", "bsi_icp.cli", *argv], env=env, capture_output=True, text=True,
                       timeout=300)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), r.stderr
