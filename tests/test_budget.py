"""The job size estimate: the demo table is small, the issue's slow jobs are refused with how to shrink them."""

from __future__ import annotations

import numpy as np
import pytest

from app.exceptions import InputError
from app.formats.lamp_files import load_lamp
from app.job.budget import MAX_GRID_CELLS, MAX_LANES, check_job_size, estimate_job_size
from app.planning.region import make_region


def _rect(w_m: float, d_m: float):
    return make_region(np.array([[0, 0, 0.7], [w_m, 0, 0.7], [w_m, d_m, 0.7], [0, d_m, 0.7]]))


def test_the_demo_table_fits() -> None:
    """The demo table (1.16 × 0.56 m) at 5 mm cells and 0.30 m: ~26 000 cells, ~9 lanes (the plan has 10)."""
    size = check_job_size(_rect(1.16, 0.56), load_lamp("seed-flashlight"), height_m=0.30, cell_m=0.005)
    assert size.grid_cells == pytest.approx(1.16 * 0.56 / 0.005**2, rel=1e-3)
    assert 8 <= size.lanes <= 11
    assert size.grid_cells < MAX_GRID_CELLS
    assert size.lanes < MAX_LANES


@pytest.mark.parametrize(
    ("w_m", "d_m", "height_m", "cell_m", "match"),
    [
        (1.16, 0.56, 0.02, 0.005, r"~132 lanes .* raise --height"),
        (5.0, 5.0, 0.30, 0.005, r"lanes"),
        (1.9, 1.9, 0.30, 0.001, r"3,610,000 dose cells \(~1\.4 GB.*use --cell 0\.002"),
    ],
)
def test_the_issues_slow_jobs_are_refused(w_m: float, d_m: float, height_m: float, cell_m: float, match: str) -> None:
    """2 cm height, 5 × 5 m, 1 mm cells on 1.9 m: refused at once with the estimate and the remedy."""
    with pytest.raises(InputError, match=match):
        check_job_size(_rect(w_m, d_m), load_lamp("seed-flashlight"), height_m=height_m, cell_m=cell_m)


def test_cells_scale_with_area_over_cell_squared() -> None:
    """Halving the cell quadruples the cells; the lanes do not change."""
    lamp = load_lamp("seed-flashlight")
    a = estimate_job_size(_rect(0.5, 0.4), lamp, height_m=0.3, cell_m=0.01)
    b = estimate_job_size(_rect(0.5, 0.4), lamp, height_m=0.3, cell_m=0.005)
    assert b.grid_cells == pytest.approx(4 * a.grid_cells, rel=1e-6)
    assert a.lanes == b.lanes
