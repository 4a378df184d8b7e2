"""SHA-256 of a report folder's files, its ``SHA256SUMS`` manifest, and checking a folder against a record."""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

MANIFEST = "SHA256SUMS"
"""The folder's own list of its files' hashes (``sha256sum -c`` format), written last."""
DATA_FILES = ("report.json", "dose_predicted.npz", "dose_executed.npz", "cells.csv")
"""The files whose hashes the certificate prints (the certificate and its picture carry those hashes)."""


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def folder_sha256(folder: Path) -> dict[str, str]:
    """{file name: SHA-256} of every regular file of a report folder but the manifest and hidden files."""
    folder = Path(folder)
    return {
        p.name: file_sha256(p)
        for p in sorted(folder.iterdir())
        if p.is_file() and p.name != MANIFEST and not p.name.startswith(".")
    }


def data_sha256(folder: Path) -> dict[str, str]:
    """{file name: SHA-256} of the data files present (``DATA_FILES``)."""
    return {name: file_sha256(Path(folder) / name) for name in DATA_FILES if (Path(folder) / name).is_file()}


def write_manifest(folder: Path) -> dict[str, str]:
    """Write ``SHA256SUMS`` for the folder's files; returns the hashes."""
    hashes = folder_sha256(folder)
    text = "".join(f"{h}  {name}\n" for name, h in hashes.items())
    (Path(folder) / MANIFEST).write_text(text)
    return hashes


def read_manifest(folder: Path) -> dict[str, str] | None:
    """The hashes the folder's ``SHA256SUMS`` lists (None when it has none)."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        return None
    out = {}
    for line in path.read_text().splitlines():
        h, _, name = line.partition("  ")
        if name:
            out[name] = h
    return out


@dataclasses.dataclass(frozen=True, kw_only=True)
class FolderCheck:
    """A report folder compared with the hashes recorded for it."""

    changed: tuple[str, ...]
    """Files whose bytes differ from the record."""
    missing: tuple[str, ...]
    """Files of the record that are gone."""
    extra: tuple[str, ...]
    """Files in the folder that the record does not list."""

    @property
    def ok(self) -> bool:
        """True when the folder holds exactly the recorded files, byte for byte."""
        return not (self.changed or self.missing or self.extra)


def check_folder(folder: Path, expected: dict[str, str]) -> FolderCheck:
    """Recompute the folder's hashes and compare them with ``expected`` ({name: SHA-256})."""
    now = folder_sha256(folder)
    return FolderCheck(
        changed=tuple(n for n in expected if n in now and now[n] != expected[n]),
        missing=tuple(n for n in expected if n not in now),
        extra=tuple(n for n in now if n not in expected),
    )
