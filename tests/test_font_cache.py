"""The certificate's font subsets from the disk cache: the same PDF bytes as cut afresh, and a fallback."""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
import pytest

from app.io import font_cache
from app.io.certificate import render_certificate


def _page() -> tuple[dict, dict]:
    rows, cols = 8, 12
    npz = {
        "T_world_grid": np.eye(4), "grid_shape": np.array([rows, cols]), "grid_cell_m": np.array(0.01),
        "grid_dose_j_per_m2": np.linspace(0.0, 160.0, rows * cols), "grid_inside": np.ones(rows * cols, dtype=bool),
    }  # fmt: skip
    report = {"required_dose_j_per_m2": 79.7, "k_m2_per_j": 0.0867, "reduction_percent": 99.9, "verdict": "fail",
              "pathogen": {"name": "Ebola Sudan (seed paper)"},
              "job": {"surface": "ward 3 — bed table ≥ 2 µ"}}  # fmt: skip
    return report, npz


def _pdf(folder: Path | None) -> bytes:
    report, npz = _page()
    with (
        matplotlib.rc_context({"pdf.fonttype": 42, "font.family": "DejaVu Sans"}),
        font_cache.cached_font_subsets(folder),
    ):
        return render_certificate(report, npz, {"cells.csv": "ab" * 32}, fmt="pdf")


def test_cached_subsets_give_the_same_pdf(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Uncached, a cache miss (which stores the subsets) and a hit: byte for byte the same PDF."""
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")  # the PDF's date and the subsets' head.modified
    fresh = _pdf(None)
    miss = _pdf(tmp_path)
    stored = sorted(tmp_path.glob("*.subset"))
    assert stored  # DejaVu Sans and its monospace (the hashes)
    hit = _pdf(tmp_path)
    assert miss == fresh
    assert hit == fresh
    assert sorted(tmp_path.glob("*.subset")) == stored


def test_unreadable_entry_is_cut_again(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "0")
    fresh = _pdf(None)
    _pdf(tmp_path)
    for entry in tmp_path.glob("*.subset"):
        entry.write_bytes(entry.read_bytes()[:-10])  # truncated
    assert _pdf(tmp_path) == fresh


def test_backend_functions_restored(tmp_path: Path) -> None:
    from matplotlib.backends import _backend_pdf_ps as pdf_ps

    before = (pdf_ps.get_glyphs_subset, pdf_ps.font_as_file)
    _pdf(tmp_path)
    assert (pdf_ps.get_glyphs_subset, pdf_ps.font_as_file) == before


def test_font_cache_dir_follows_the_scene_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("UVBOT_CACHE_DIR", str(tmp_path))
    assert font_cache.font_cache_dir() == tmp_path / font_cache.SUBDIR
    monkeypatch.setenv("UVBOT_CACHE_DIR", "off")
    assert font_cache.font_cache_dir() is None
