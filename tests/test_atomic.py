"""Output folders and files: checked before the work, and write failures reported as OutputError."""

import errno

import pytest

from bsi_icp.atomic import atomic_path, output_dir, output_file, staged_files, write_json
from bsi_icp.errors import OutputError


def test_output_dir_creates_nested_folders(tmp_path):
    out = output_dir(tmp_path / "a" / "b")
    assert out.is_dir() and list(out.iterdir()) == []   # the write probe leaves nothing behind


def test_output_dir_under_a_file_names_the_file(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match=r"f/sub/deeper: cannot write here: .*f is a file, not a folder; "
                                          r"choose another --output"):
        output_dir(tmp_path / "f" / "sub" / "deeper", "--output")


def test_output_dir_that_cannot_be_created(tmp_path):
    with pytest.raises(OutputError, match="cannot write here"):
        output_dir("/proc/bsi-icp-test-no-such-folder")


def test_output_file_refuses_a_folder_and_checks_its_folder(tmp_path):
    with pytest.raises(OutputError, match="is a folder, expected a file name; choose another --csv"):
        output_file(tmp_path, "--csv")
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="r.html: cannot write here"):
        output_file(tmp_path / "f" / "r.html")
    assert output_file(tmp_path / "new" / "r.html") == tmp_path / "new" / "r.html"
    assert (tmp_path / "new").is_dir()


def test_atomic_write_under_a_file_is_an_output_error(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="cannot write here"):
        write_json(tmp_path / "f" / "metrics.json", {"a": 1})


def test_full_disk_while_writing_is_an_output_error_and_leaves_no_file(tmp_path):
    target = tmp_path / "m.json"
    with pytest.raises(OutputError, match="No space left on device"):
        with atomic_path(target) as tmp:
            tmp.write_text("partial")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert not target.exists() and list(tmp_path.iterdir()) == []


def test_other_errors_while_writing_pass_through(tmp_path):
    with pytest.raises(ValueError, match="not a file-system error"):
        with atomic_path(tmp_path / "m.json"):
            raise ValueError("not a file-system error")
    assert list(tmp_path.iterdir()) == []


def test_staged_files_appear_together_or_not_at_all(tmp_path):
    folder = tmp_path / "img"
    folder.mkdir()
    (folder / "other.png").write_bytes(b"kept")
    (folder / "a.png").write_bytes(b"old a")
    with pytest.raises(RuntimeError):
        with staged_files(folder) as stage:
            (stage / "a.png").write_bytes(b"new a")
            raise RuntimeError("killed half-way through the figures")
    assert sorted(p.name for p in folder.iterdir()) == ["a.png", "other.png"]   # no staging folder left
    assert (folder / "a.png").read_bytes() == b"old a"
    with staged_files(folder) as stage:
        (stage / "a.png").write_bytes(b"new a")
        (stage / "b.png").write_bytes(b"new b")
    assert sorted(p.name for p in folder.iterdir()) == ["a.png", "b.png", "other.png"]
    assert (folder / "a.png").read_bytes() == b"new a"


def test_rotations_figures_leave_the_folder_as_it_was_on_failure(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from bsi_icp.commands.rotations import app
    from bsi_icp.report import rotation_figures

    def half(out, **kw):
        (out / "rotations_karcher.png").write_bytes(b"png")
        raise RuntimeError("stopped after the first figure")

    monkeypatch.setattr(rotation_figures, "write_docs_figures", half)
    res = CliRunner().invoke(app, ["figures", "-o", str(tmp_path / "img")])
    assert isinstance(res.exception, RuntimeError), res.output
    assert list((tmp_path / "img").iterdir()) == []
