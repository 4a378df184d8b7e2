"""Cloud files checked against their own header: whole files pass, partial or inconsistent ones are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from app.exceptions import CloudError
from app.world.cloud_headers import check_xyz_rows, expected_pcd_points, expected_ply_points


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    """100 points written by Open3D as binary and ASCII PLY and PCD."""
    d = tmp_path_factory.mktemp("headers")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).uniform(-1, 1, (100, 3))))
    out = {}
    for name, ascii_ in (("b.ply", False), ("a.ply", True), ("b.pcd", False), ("a.pcd", True)):
        o3d.io.write_point_cloud(d / name, pc, write_ascii=ascii_)
        out[name] = (d / name).read_bytes()
    return out


def _count(name: str, data: bytes) -> int:
    p = Path(name)
    return expected_ply_points(p, data) if name.endswith(".ply") else expected_pcd_points(p, data)


@pytest.mark.parametrize("name", ["b.ply", "a.ply", "b.pcd", "a.pcd"])
def test_whole_files_announce_their_points(written: dict[str, bytes], name: str) -> None:
    """A file as written holds exactly the points its header announces."""
    assert _count(name, written[name]) == 100


@pytest.mark.parametrize("name", ["b.ply", "a.ply", "b.pcd", "a.pcd"])
@pytest.mark.parametrize("keep", [0.5, 0.99])
def test_cut_files_are_refused(written: dict[str, bytes], name: str, keep: float) -> None:
    """Half a file, or one cut near its end, is refused as a partial cloud."""
    data = written[name]
    with pytest.raises(CloudError, match=r"partial cloud|cut short"):
        _count(name, data[: int(len(data) * keep)])


@pytest.mark.parametrize(
    ("name", "old", "new"), [("b.ply", b"vertex 100", b"vertex 90"), ("a.pcd", b"POINTS 100", b"POINTS 90")]
)
def test_a_corrupt_count_is_refused(written: dict[str, bytes], name: str, old: bytes, new: bytes) -> None:
    """A header announcing fewer points than the file holds is refused (PLY: bytes left over; PCD: ≠ WIDTH)."""
    with pytest.raises(CloudError, match="corrupt"):
        _count(name, written[name].replace(old, new, 1))


def test_xyz_rows_must_be_three_numbers() -> None:
    """XYZ has no header: every non-empty line must start with three numbers."""
    assert check_xyz_rows(Path("c.xyz"), b"1 2 3\n\n4 5 6 7\n") == 2
    with pytest.raises(CloudError, match="line 2"):
        check_xyz_rows(Path("c.xyz"), b"1 2 3\n4 5\n")
