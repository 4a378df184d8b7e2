"""A disk cache of the certificate's embedded font subsets (matplotlib's PDF backend, TrueType fonts).

The certificate embeds its fonts as TrueType subsets (``pdf.fonttype`` 42: the text stays text, ≥ and — and
² included). matplotlib cuts each subset with fontTools, reading the whole font file every time: about half a
second of CPU per certificate, for the same few fonts and mostly the same glyphs on every page. The subset is
a pure function of the font file, the glyphs and the two libraries' versions, so it is kept on disk under a
key that hashes them (the font by path, size and modification time): the same bytes matplotlib would embed,
except for the subset's own ``head.modified`` timestamp, which is the time it was first cut.

Where: the scene cache's directory (``app/job/scene_cache.py``: ``$UVBOT_CACHE_DIR``, ``off`` turns both
off), under ``font_subsets/``. A cache that cannot be read or written is ignored (the subset is cut as before),
and so is a matplotlib whose private subsetting functions are not the ones this was written against.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import io
import json
import os
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

SUBDIR = "font_subsets"
FORMAT = "1"
"""Bumped when what is stored changes."""
_lock = threading.Lock()


class _SubsetBytes:
    """A cut subset as the bytes matplotlib's ``font_as_file`` would have written (stands in for the TTFont)."""

    def __init__(self, data: bytes) -> None:
        self.data = data


class _Subset:
    """What matplotlib's ``get_glyphs_subset`` yields: the subset font and {original glyph: subset glyph}."""

    def __init__(self, data: bytes, glyph_index_map: dict[int, int]) -> None:
        self.font = _SubsetBytes(data)
        self.glyph_index_map = glyph_index_map


@functools.cache
def _versions() -> str:
    out = [FORMAT]
    for lib in ("matplotlib", "fonttools"):
        try:
            out.append(f"{lib}={metadata.version(lib)}")
        except metadata.PackageNotFoundError:
            out.append(f"{lib}=?")
    return ";".join(out)


def subset_key(fontfile: Any, glyphs: Iterable[int]) -> str | None:
    """The cache key of one subset: the font file (path, face, size, mtime), its glyphs, the libraries' versions.

    None when the font file cannot be stat'ed (then nothing is cached).
    """
    path = os.fspath(fontfile)
    try:
        st = os.stat(path)
    except OSError:
        return None
    face = getattr(fontfile, "face_index", 0)
    text = f"{_versions()}|{path}|{face}|{st.st_size}|{st.st_mtime_ns}|{sorted(int(g) for g in glyphs)}"
    return hashlib.blake2b(text.encode(), digest_size=20).hexdigest()


def _read(path: Path) -> _Subset | None:
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        blob = path.read_bytes()
        head, _, data = blob.partition(b"\n")
        meta = json.loads(head)
        if len(data) != meta["bytes"]:
            return None
        return _Subset(data, {int(k): int(v) for k, v in meta["map"].items()})
    return None


def _write(path: Path, data: bytes, glyph_index_map: dict[int, int]) -> None:
    """Write the entry aside, then rename it into place (a reader never sees half an entry)."""
    with contextlib.suppress(OSError):
        path.parent.mkdir(parents=True, exist_ok=True)
        head = json.dumps({"bytes": len(data), "map": {str(k): int(v) for k, v in glyph_index_map.items()}})
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(head.encode() + b"\n" + data)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def _cached_subsetting(
    subset_fn: Callable[..., Any], as_file_fn: Callable[[Any], io.BytesIO], folder: Path
) -> tuple[Callable[..., Any], Callable[[Any], io.BytesIO]]:
    """Replacements of matplotlib's ``get_glyphs_subset`` and ``font_as_file`` that keep subsets in ``folder``."""

    @contextlib.contextmanager
    def get_glyphs_subset(fontfile: Any, glyphs: Any) -> Iterator[Any]:
        glyphs = list(glyphs)
        key = subset_key(fontfile, glyphs)
        hit = None if key is None else _read(folder / f"{key}.subset")
        if hit is not None:
            yield hit
            return
        with subset_fn(fontfile, glyphs) as cut:
            data = as_file_fn(cut.font).getvalue()
            glyph_index_map = dict(cut.glyph_index_map)
        if key is not None:
            _write(folder / f"{key}.subset", data, glyph_index_map)
        yield _Subset(data, glyph_index_map)

    def font_as_file(font: Any) -> io.BytesIO:
        return io.BytesIO(font.data) if isinstance(font, _SubsetBytes) else as_file_fn(font)

    return get_glyphs_subset, font_as_file


@contextlib.contextmanager
def cached_font_subsets(folder: Path | None) -> Iterator[None]:
    """Within: matplotlib's PDF backend takes its font subsets from ``folder`` (cut and stored on a miss).

    ``folder`` None, or a matplotlib without the expected private functions: nothing changes. Calls from
    several threads take turns (the backend's module functions are swapped while a certificate is drawn).
    """
    from matplotlib.backends import _backend_pdf_ps as pdf_ps

    subset_fn = getattr(pdf_ps, "get_glyphs_subset", None)
    as_file_fn = getattr(pdf_ps, "font_as_file", None)
    if folder is None or subset_fn is None or as_file_fn is None:
        yield
        return
    with _lock:
        pdf_ps.get_glyphs_subset, pdf_ps.font_as_file = _cached_subsetting(subset_fn, as_file_fn, folder)
        try:
            yield
        finally:
            pdf_ps.get_glyphs_subset, pdf_ps.font_as_file = subset_fn, as_file_fn


def font_cache_dir() -> Path | None:
    """The font subsets' directory (in the scene cache's), or None when the cache is turned off."""
    from app.job.scene_cache import cache_dir

    base = cache_dir()
    return None if base is None else base / SUBDIR
