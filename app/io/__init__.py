"""File formats at the edges of the app: lamp files, sensor recordings, point clouds, reports.

Names are imported on first use, so a command that reads sensors does not pay for Open3D.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # what __getattr__ hands out, for type checkers
    from app.io.cloud_io import CLOUD_FORMATS, load_cloud, parse_cloud_to_base, rpy_to_matrix, voxel_downsample
    from app.io.lamp_files import load_lamp
    from app.io.report import build_report, write_report, write_report_folder

_LAZY = {
    "CLOUD_FORMATS": "app.io.cloud_io",
    "load_cloud": "app.io.cloud_io",
    "parse_cloud_to_base": "app.io.cloud_io",
    "rpy_to_matrix": "app.io.cloud_io",
    "voxel_downsample": "app.io.cloud_io",
    "load_lamp": "app.io.lamp_files",
    "build_report": "app.io.report",
    "write_report": "app.io.report",
    "write_report_folder": "app.io.report",
}

__all__ = [  # noqa: RUF022 - grouped by module, as in _LAZY
    "CLOUD_FORMATS",
    "load_cloud",
    "parse_cloud_to_base",
    "rpy_to_matrix",
    "voxel_downsample",
    "load_lamp",
    "build_report",
    "write_report",
    "write_report_folder",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'app.io' has no attribute {name!r}")
