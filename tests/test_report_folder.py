"""Report folders are whole or absent: staged beside the target, swapped in, the place checked up front."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from app.exceptions import InputError
from app.io.report_folder import MARKER, check_out_dir, staged_folder, user_umask


def _write(folder: Path, **files: str) -> None:
    for name, text in files.items():
        (folder / name).write_text(text)


def test_a_new_report_replaces_the_old_one_whole(tmp_path: Path) -> None:
    """An earlier report's files (a stale dose_executed.npz) are gone once a new report is published."""
    out = tmp_path / "out"
    with staged_folder(out) as stage:
        _write(stage, **{"report.json": "old", "dose_executed.npz": "old"})
    with staged_folder(out) as stage:
        assert (stage / MARKER).is_file()  # a stage says what it is while it is written
        _write(stage, **{"report.json": "new"})
    assert sorted(p.name for p in out.iterdir()) == ["report.json"]
    assert (out / "report.json").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_failure_mid_write_leaves_the_earlier_report(tmp_path: Path) -> None:
    """A full disk (any exception) while writing leaves the earlier report as it was, and no stage behind."""
    out = tmp_path / "out"
    with staged_folder(out) as stage:
        _write(stage, **{"report.json": "old"})

    def full_disk() -> None:
        with staged_folder(out) as stage:
            _write(stage, **{"report.json": "half"})
            raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        full_disk()
    assert (out / "report.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_killed_run_leaves_a_marked_stage_that_the_next_run_removes(tmp_path: Path) -> None:
    """A run killed mid-write leaves only a hidden stage holding .INCOMPLETE.txt; the next run removes it."""
    out = tmp_path / "out"
    code = (
        "import os, sys\n"
        "from app.io.report_folder import staged_folder\n"
        f"with staged_folder({str(out)!r}) as stage:\n"
        "    (stage / 'report.json').write_text('half')\n"
        "    os._exit(9)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=False, cwd=Path(__file__).resolve().parents[1])
    stages = [p for p in tmp_path.iterdir() if p.name.startswith(".out.incomplete-")]
    assert len(stages) == 1
    assert not out.exists()
    assert "unfinished uvbot report" in (stages[0] / MARKER).read_text()
    with staged_folder(out) as stage:
        _write(stage, **{"report.json": "whole"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_files_get_the_users_umask(tmp_path: Path) -> None:
    """Report files are created with the user's umask (mkstemp alone would make them 0600)."""
    with staged_folder(tmp_path / "out") as stage:
        _write(stage, **{"report.json": "{}"})
    mask = os.umask(0)
    os.umask(mask)
    assert user_umask() == mask
    assert (tmp_path / "out" / "report.json").stat().st_mode & 0o777 == 0o666 & ~mask
    assert (tmp_path / "out").stat().st_mode & 0o777 == 0o777 & ~mask


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda d: (d / "f").write_text("x") and d / "f", "is an existing file"),
        (lambda d: (d / "f").write_text("x") and d / "f" / "run", "which is a file"),
        (lambda d: Path("/proc/uvbot-report"), "cannot create a folder in '/proc'"),
        (lambda d: ((d / "mine").mkdir(), (d / "mine" / "thesis.tex").write_text("x")) and d / "mine", "thesis.tex"),
    ],
)
def test_unusable_places_are_refused_up_front(tmp_path: Path, make, match: str) -> None:
    """A file, a path under a file, /proc, or a folder of someone else's files: refused, naming it."""
    with pytest.raises(InputError, match=match):
        check_out_dir(make(tmp_path))


def test_usable_places_pass(tmp_path: Path) -> None:
    """A new path (parents included), an empty folder and an earlier report's folder are fine."""
    check_out_dir(tmp_path / "a" / "b")
    (tmp_path / "empty").mkdir()
    check_out_dir(tmp_path / "empty")
    with staged_folder(tmp_path / "earlier") as stage:
        _write(stage, **{"report.json": "{}", "cells.csv": "", "heatmap.png": ""})
    check_out_dir(tmp_path / "earlier")


def test_a_manifest_written_in_the_stage_holds_after_publishing(tmp_path: Path) -> None:
    """SHA256SUMS drawn in the stage (the certificate's) lists exactly the published files: the marker is hidden."""
    from app.io.manifest import folder_sha256, read_manifest, write_manifest

    with staged_folder(tmp_path / "out") as stage:
        _write(stage, **{"report.json": "{}", "cells.csv": "x"})
        write_manifest(stage)
    assert read_manifest(tmp_path / "out") == folder_sha256(tmp_path / "out")
