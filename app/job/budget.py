"""The size of a job, estimated before planning, so that a job too large to plan is refused at once.

Without it a 2 cm working height was refused after 107 s, a 5 × 5 m region after 79 s, and 1 mm cells
on a 1.9 m square ran for minutes at 2 GB. The estimate needs only the region and the lamp: dose-grid
cells (area / cell²), lanes (the region's narrower extent over a lane spacing of ~0.4 footprint radii,
what the optimal rule picks for the seed lamp: 6.1 cm at 0.30 m), and lamp samples × the cells each
touches (4 mm sub-steps along ~area / spacing of path).
"""

from __future__ import annotations

import dataclasses
import math

from app.dose.lamp import Lamp
from app.exceptions import InputError
from app.planning.region import Region

MAX_GRID_CELLS = 1_000_000
"""Dose-grid cells at most (1 mm cells on 1 m², 5 mm cells on 25 m²): 0.78 M cells plan in 39 s."""
MAX_LANES = 60
"""Lanes at most over the region's narrower extent (the demo table: 10)."""
MAX_KERNEL_PAIRS = 1e9
"""Lamp sub-steps × cells under the footprint, per dose map, at most (0.26 G for 1 mm cells on 0.78 m²)."""
BYTES_PER_CELL = 400
"""Peak memory per dose-grid cell through planning, measured: 0.78 M cells added 290 MB to the 450 MB of
the loaded app [B]."""
LANE_SPACING_PER_RADIUS = 0.4
"""Lane spacing over the footprint radius the estimate assumes."""
SUB_STEP_M = 0.004
"""The accumulator's sub-step along the lamp path [m]."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class JobSize:
    """What planning a job will take, estimated."""

    grid_cells: int
    lanes: int
    lane_spacing_m: float
    kernel_pairs: float
    """Lamp sub-steps × cells under the footprint for one dose map."""
    memory_bytes: float


def estimate_job_size(region: Region, lamp: Lamp, *, height_m: float, cell_m: float) -> JobSize:
    """The job's size from its region, lamp, working height [m] and cell size [m], before any planning."""
    rect = region.shape.minimum_rotated_rectangle
    xs, ys = rect.exterior.xy  # pyright: ignore[reportAttributeAccessIssue]
    sides = [math.dist((xs[i], ys[i]), (xs[i + 1], ys[i + 1])) for i in range(2)]
    narrow = min(sides) if min(sides) > 0 else max(sides)
    radius = lamp.footprint_radius_m(height_m)
    spacing = max(LANE_SPACING_PER_RADIUS * radius, 1e-6)
    cells = region.area_m2 / cell_m**2
    path_m = region.area_m2 / spacing + narrow
    pairs = (path_m / SUB_STEP_M) * min(cells, math.pi * radius**2 / cell_m**2)
    return JobSize(
        grid_cells=math.ceil(cells),
        lanes=max(1, math.ceil(narrow / spacing)),
        lane_spacing_m=spacing,
        kernel_pairs=pairs,
        memory_bytes=cells * BYTES_PER_CELL,
    )


def check_job_size(region: Region, lamp: Lamp, *, height_m: float, cell_m: float) -> JobSize:
    """The job's size, or InputError with the estimate and how to make it smaller.

    Raises:
        InputError: too many grid cells, lanes or kernel evaluations to plan in reasonable time and memory.
    """
    size = estimate_job_size(region, lamp, height_m=height_m, cell_m=cell_m)
    area = region.area_m2
    if size.grid_cells > MAX_GRID_CELLS:
        fit = math.sqrt(area / MAX_GRID_CELLS) * 1000
        raise InputError(
            f"the region ({area:.2f} m²) at {cell_m * 1000:g} mm cells is {size.grid_cells:,} dose cells"
            f" (~{size.memory_bytes / 1e9:.1f} GB; at most {MAX_GRID_CELLS:,}): use --cell {math.ceil(fit) / 1000:g}"
            " or larger, or mark a smaller region"
        )
    if size.lanes > MAX_LANES:
        raise InputError(
            f"the region needs ~{size.lanes} lanes {size.lane_spacing_m * 100:.1f} cm apart at a {height_m:g} m"
            f" working height (at most {MAX_LANES}; the footprint is {lamp.footprint_radius_m(height_m) * 100:.1f} cm"
            " in radius): raise --height, or mark a smaller region and plan it in parts"
        )
    if size.kernel_pairs > MAX_KERNEL_PAIRS:
        raise InputError(
            f"the dose maps would take ~{size.kernel_pairs:.2g} lamp-sample × cell evaluations each (at most"
            f" {MAX_KERNEL_PAIRS:.0g}): use a larger --cell, or mark a smaller region"
        )
    return size
