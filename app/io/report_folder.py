"""A report folder is whole or absent: checked before the run, built beside its place, then swapped in.

A run writes its files into a hidden stage folder next to the target (``.out.incomplete-XXXX``, holding an
``.INCOMPLETE.txt`` that says what it is while it is being written), then exchanges it with the target in
one rename (Linux ``renameat2(RENAME_EXCHANGE)``; elsewhere two renames). A kill or a full disk mid-write
leaves the previous report untouched and at most a stage folder that says what it is; the next run to
the same place removes stages whose process is gone. Files get the user's umask (``mkstemp`` would make
them 0600).
"""

from __future__ import annotations

import contextlib
import ctypes
import datetime as dt
import fnmatch
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from app.exceptions import InputError

MARKER = ".INCOMPLETE.txt"
"""The file a stage folder holds until it is published (hidden: a report's SHA256SUMS lists no hidden file)."""
REPORT_FILE_PATTERNS = ("report.json", "*.npz", "*.png", "*.csv", "*.pdf", "SHA256SUMS", MARKER)
"""What a report folder may hold; a folder holding anything else is not replaced."""
_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def user_umask() -> int:
    """The process's umask, read without changing it (``os.umask`` would race other threads)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def check_out_dir(out_dir: Path, *, label: str = "--out") -> None:
    """Refuse, before any planning, a report place that cannot take a report.

    Raises:
        InputError: ``out_dir`` is a file, lies under a file, cannot be created (read-only, /proc), or is a
            folder holding files that are not a report's (it would be replaced whole).
    """
    p = Path(out_dir)
    if p.exists() and not p.is_dir():
        raise InputError(f"{label} {str(p)!r} is an existing file, not a folder: give a folder for the report")
    if p.is_dir():
        names = [c.name for c in p.iterdir() if not c.name.startswith(".")]
        foreign = sorted(
            n for n in names if (p / n).is_dir() or not any(fnmatch.fnmatch(n, pat) for pat in REPORT_FILE_PATTERNS)
        )
        if foreign or (names and not ({"report.json", MARKER} & set(names))):
            shown = ", ".join(foreign[:5] or names[:5])
            raise InputError(
                f"{label} {str(p)!r} holds files that are not a uvbot report ({shown}): a report replaces its folder"
                " whole, so give a new or empty folder, or an earlier report's folder"
            )
    ancestor = p.absolute()
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise InputError(
            f"{label} {str(p)!r} lies under {str(ancestor)!r}, which is a file: no folder can be made there"
        )
    try:
        Path(tempfile.mkdtemp(dir=ancestor, prefix=".uvbot-probe-")).rmdir()
    except OSError as exc:
        raise InputError(f"{label} {str(p)!r}: cannot create a folder in {str(ancestor)!r} ({exc.strerror})") from None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove_stale_stages(parent: Path, name: str) -> None:
    """Remove stage folders of ``name`` left by processes that are gone (killed mid-write)."""
    for stage in parent.glob(f".{name}.incomplete-*"):
        try:
            pid = int((stage / MARKER).read_text().split("process ", 1)[1].split()[0])
        except (OSError, IndexError, ValueError):
            pid = -1
        if pid == os.getpid() or (pid > 0 and _pid_alive(pid)):
            continue
        shutil.rmtree(stage, ignore_errors=True)


def _apply_umask(folder: Path) -> None:
    mask = user_umask()
    folder.chmod(0o777 & ~mask)
    for f in folder.rglob("*"):
        f.chmod((0o777 if f.is_dir() else 0o666) & ~mask)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one atomic rename (Linux ≥ 3.15); False where that is not available."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def _publish(stage: Path, target: Path) -> None:
    if not target.exists():
        os.rename(stage, target)
    elif _exchange(stage, target):
        shutil.rmtree(stage)  # now the previous report
    else:
        old = target.with_name(f".{target.name}.old-{os.getpid()}")
        os.rename(target, old)
        os.rename(stage, target)
        shutil.rmtree(old, ignore_errors=True)
    with contextlib.suppress(OSError):  # the renames reach the disk
        fd = os.open(target.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def staged_folder(target: Path) -> Iterator[Path]:
    """Yield an empty stage folder beside ``target``; on a clean exit it replaces ``target`` whole.

    On an exception the stage is removed and ``target`` (an earlier report, or nothing) is left as it was.
    """
    target = Path(target).absolute()
    target.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_stages(target.parent, target.name)
    stage = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.incomplete-"))
    try:
        started = dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")
        (stage / MARKER).write_text(
            f"An unfinished uvbot report for {target.name}, started {started} by process {os.getpid()}.\n"
            "It becomes the report folder only when every file is written; if it is still here, that run was"
            " stopped mid-write and this folder can be deleted.\n"
        )
        yield stage
        (stage / MARKER).unlink()
        _apply_umask(stage)
        _publish(stage, target)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
