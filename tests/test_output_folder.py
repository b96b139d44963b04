"""All-or-nothing output folders: a run writes into a staging folder beside -o and renames it
into place when complete; a kill, a full disk or an error at any moment leaves the old folder or
the complete new one, never a mix; a non-empty -o is refused unless --overwrite."""

import errno
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bsi_icp import atomic
from bsi_icp.cli import main
from bsi_icp.errors import OutputError
from bsi_icp.mesh.io import save_surface
from bsi_icp.mesh.shapes import demo_pair

ROOT = Path(__file__).resolve().parents[1]
FAST = ["--align", "none", "--cage", "enclosing", "--cage-tets", "200", "--iterations", "2", "--solver", "clarabel",
        "-q"]


def snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def run(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main(args)
    return exc.value.code, capsys.readouterr().err.strip().splitlines()


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("pair")
    SV, SF, TV, TF = demo_pair(seed=2, subdivisions=2)
    save_surface(d / "s.ply", SV, SF)
    save_surface(d / "t.ply", TV, TF)
    return d / "s.ply", d / "t.ply"


@pytest.fixture(scope="module")
def result(pair):
    """One registration, reused: these tests are about how its files reach the folder."""
    from bsi_icp.registration.api import register

    return register(*pair, {"align": "none", "cage": "enclosing", "cage_tets": 200, "iterations": 2,
                            "solver": "clarabel", "hks_eigenpairs": 20})


@pytest.fixture
def cached(result, monkeypatch):
    import bsi_icp.registration.api as api

    monkeypatch.setattr(api, "register", lambda *a, **k: result)
    return result


def old_folder(path: Path) -> dict:
    path.mkdir()
    (path / "metrics.json").write_text('{"iterations": 1}\n')
    (path / "s_deformed.ply").write_text("old\n")
    (path / "notes.txt").write_text("a file the new run does not write\n")
    return snapshot(path)


def test_non_empty_folder_is_refused_without_overwrite(pair, cached, tmp_path, capsys):
    out = tmp_path / "out"
    before = old_folder(out)
    code, err = run(["register", *map(str, pair), "-o", str(out), *FAST], capsys)
    assert code == 2 and len(err) == 1 and "not empty" in err[0] and "--overwrite" in err[0]
    assert snapshot(out) == before


def test_overwrite_replaces_the_folder_whole(pair, cached, tmp_path, capsys):
    out = tmp_path / "out"
    old_folder(out)
    code, _ = run(["register", *map(str, pair), "-o", str(out), "--overwrite", *FAST], capsys)
    assert code == 0
    names = set(snapshot(out))
    assert "notes.txt" not in names and {"metrics.json", "s_deformed.ply", "cage_rest.vtu", "history.json"} <= names
    assert [p.name for p in tmp_path.iterdir()] == ["out"]   # no staging folder left


@pytest.mark.parametrize("fail_at", range(0, 9))
def test_full_disk_at_any_write_leaves_the_old_folder(pair, cached, tmp_path, capsys, monkeypatch, fail_at):
    out = tmp_path / "out"
    before = old_folder(out)
    real, calls = os.replace, []

    def replace(a, b):
        calls.append(b)
        if len(calls) == fail_at + 1:
            raise OSError(errno.ENOSPC, "No space left on device", str(b))
        return real(a, b)

    monkeypatch.setattr(atomic.os, "replace", replace)   # every file is written by atomic.atomic_path
    code, err = run(["register", *map(str, pair), "-o", str(out), "--overwrite", *FAST], capsys)
    if fail_at < len(calls):
        assert code == 2 and len(err) == 1 and "No space left" in err[0]
        assert snapshot(out) == before
    else:   # every file was written before the failure point: the new folder is complete
        assert code == 0 and "notes.txt" not in snapshot(out)
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


def test_failed_swap_keeps_the_old_folder(tmp_path, monkeypatch):
    out = tmp_path / "out"
    before = old_folder(out)
    stage = atomic.output_folder(out, overwrite=True)
    (stage.path / "metrics.json").write_text("new\n")
    monkeypatch.setattr(atomic, "_exchange", lambda a, b: (_ for _ in ()).throw(OSError(errno.EIO, "I/O error", str(b))))
    with pytest.raises(OutputError, match="I/O error"):
        stage.commit()
    assert snapshot(out) == before


def test_output_names_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for bad in ("", ".", str(tmp_path), str(tmp_path.parent)):
        with pytest.raises(OutputError):
            atomic.output_folder(bad, overwrite=True)
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="is a file"):
        atomic.output_folder(tmp_path / "f")


def test_files_get_the_umask_modes(pair, cached, tmp_path, capsys):
    old = os.umask(0o027)
    try:
        code, _ = run(["register", *map(str, pair), "-o", str(tmp_path / "out"), *FAST], capsys)
    finally:
        os.umask(old)
    assert code == 0
    assert (tmp_path / "out").stat().st_mode & 0o777 == 0o750
    modes = {p.name: p.stat().st_mode & 0o777 for p in (tmp_path / "out").iterdir()}
    assert set(modes.values()) == {0o640}, modes


def test_killed_register_leaves_old_folder_or_complete_new_one(pair, tmp_path):
    """A real `bsi-icp register`, killed (SIGKILL) as soon as its first output file appears,
    then run again to the end: -o is the old folder, then the complete new one."""
    out = tmp_path / "out"
    before = old_folder(out)
    cmd = [sys.executable, "-m", "bsi_icp.cli", "register", *map(str, pair), "-o", str(out), "--overwrite", *FAST]
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    killed_during_write = False
    try:
        deadline = time.time() + 600
        while proc.poll() is None and time.time() < deadline:
            stages = [p for p in tmp_path.iterdir() if p.name.startswith(".out.partial-")]
            if stages and any(stages[0].iterdir()):
                proc.send_signal(signal.SIGKILL)
                killed_during_write = True
                break
            time.sleep(0.002)
    finally:
        if proc.poll() is None and not killed_during_write:
            proc.kill()
        proc.wait()
    assert killed_during_write, "the run ended before it could be killed during its write"
    assert snapshot(out) == before      # the old folder, whole
    leftovers = [p for p in tmp_path.iterdir() if p.name != "out"]
    assert leftovers and all(p.name.startswith(".out.partial-") for p in leftovers)

    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    new = snapshot(out)
    assert "notes.txt" not in new and {"metrics.json", "s_deformed.ply", "cage_deformed.vtu", "config.yaml"} <= set(new)
    assert [p.name for p in tmp_path.iterdir()] == ["out"]   # the killed run's staging folder is cleaned


def test_deform_and_demo_stage_their_folders(tmp_path, capsys, monkeypatch):
    out = tmp_path / "d"
    before = old_folder(out)
    cfg = ROOT / "configs" / "paper" / "fig2_a_arap.yaml"
    code, err = run(["deform", str(cfg), "-o", str(out), "-q"], capsys)
    assert code == 2 and "not empty" in err[0] and snapshot(out) == before
    code, err = run(["demo", "-o", str(out), "-q"], capsys)
    assert code == 2 and "not empty" in err[0] and snapshot(out) == before
    np.testing.assert_equal(sorted(p.name for p in tmp_path.iterdir()), ["d"])
