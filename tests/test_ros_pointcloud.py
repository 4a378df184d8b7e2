"""PointCloud2 as rosbridge sends it (JSON, base64 data): decoded with numpy from its layout, NaN points dropped."""

from __future__ import annotations

import base64
import time
from pathlib import Path

import numpy as np
import pytest

from app.exceptions import RobotFaultError
from app.ros.scan import decode_pointcloud2, encode_xyzrgb
from tests.ros_rig import RosRig, start_sim_robot


def _message(data: bytes, fields, *, h: int, w: int, step: int, row_step: int, big: bool = False) -> dict:
    return {"header": {"stamp": {"secs": 5, "nsecs": 250_000_000}, "frame_id": "head_camera_rgb_optical_frame"},
            "height": h, "width": w, "fields": fields, "is_bigendian": big, "point_step": step,
            "row_step": row_step, "data": base64.b64encode(data).decode(), "is_dense": False}  # fmt: skip


def test_encode_decode_round_trip_drops_nan():
    """An organized XYZRGB cloud with holes → PointCloud2 → the finite points and colours, exactly (float32)."""
    rng = np.random.default_rng(0)
    pts = rng.uniform(-2, 2, (4, 5, 3)).astype(np.float32)
    pts[1, 2] = np.nan
    pts[3, 0, 2] = np.nan
    rgb = rng.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    data, fields = encode_xyzrgb(pts, rgb)
    cloud = decode_pointcloud2(_message(data, fields, h=4, w=5, step=32, row_step=160))
    ok = np.all(np.isfinite(pts), axis=-1)
    assert cloud.points_m.shape == (18, 3)
    np.testing.assert_array_equal(cloud.points_m, pts[ok].astype(np.float64))
    np.testing.assert_array_equal(cloud.colors_rgb, rgb[ok])
    assert cloud.frame_id == "head_camera_rgb_optical_frame"
    assert cloud.stamp_s == pytest.approx(5.25)


def test_decode_follows_the_layout_padding_and_byte_order():
    """Fields at other offsets, float64 x, padded rows and big-endian data decode to the same points."""
    pts = np.array([[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], [[7.0, 8.0, 9.0], [np.nan, 0.0, 0.0]]])
    step, row_step = 24, 2 * 24 + 8  # each row padded by 8 bytes
    buf = bytearray(2 * row_step)
    for r in range(2):
        for c in range(2):
            base = r * row_step + c * step
            buf[base + 4 : base + 12] = np.array(pts[r, c, 0], ">f8").tobytes()
            buf[base + 12 : base + 16] = np.array(pts[r, c, 1], ">f4").tobytes()
            buf[base + 16 : base + 20] = np.array(pts[r, c, 2], ">f4").tobytes()
    fields = [{"name": "x", "offset": 4, "datatype": 8, "count": 1},
              {"name": "y", "offset": 12, "datatype": 7, "count": 1},
              {"name": "z", "offset": 16, "datatype": 7, "count": 1}]  # fmt: skip
    cloud = decode_pointcloud2(_message(bytes(buf), fields, h=2, w=2, step=step, row_step=row_step, big=True))
    np.testing.assert_array_equal(cloud.points_m, pts.reshape(-1, 3)[:3])
    assert cloud.colors_rgb is None


def test_decode_refuses_short_data_and_missing_fields():
    """Data shorter than the layout, or no x/y/z: a RobotFaultError saying so."""
    data, fields = encode_xyzrgb(np.zeros((2, 2, 3)), np.zeros((2, 2, 3)))
    with pytest.raises(RobotFaultError, match="needs 3 rows"):
        decode_pointcloud2(_message(data, fields, h=3, w=2, step=32, row_step=64))
    with pytest.raises(RobotFaultError, match="no x, y, z"):
        decode_pointcloud2(_message(data, fields[1:], h=2, w=2, step=32, row_step=64))


def test_decoded_cloud_from_the_real_bridge_equals_the_published_points(ros_rig: RosRig, tmp_path: Path):
    """A 640×480 head-camera cloud published by the rospy node, through rosbridge: the decoded points are its own."""
    from app.ros.bridge import RosBridge
    from app.ros.profile import load_profile
    from app.ros.scan import take_cloud

    dump = tmp_path / "clouds"
    dump.mkdir()
    robot = start_sim_robot(ros_rig, tmp_path, "--dump-clouds", str(dump))
    bridge = RosBridge(ros_rig.url)
    try:
        msg = take_cloud(bridge, load_profile(), after_s=0.0, timeout_s=30.0)
        cloud = decode_pointcloud2(msg)
        stamp = msg["header"]["stamp"]
        path = dump / f"cloud_{stamp['secs']}_{stamp['nsecs']:09d}.npy"
        deadline = time.monotonic() + 5.0
        while not path.is_file() and time.monotonic() < deadline:
            time.sleep(0.05)
        published = np.load(path)
    finally:
        bridge.close()
        robot.stop()
    assert (msg["height"], msg["width"], msg["point_step"]) == (480, 640, 32)
    assert 50_000 < len(published) < 640 * 480  # a real view with holes
    np.testing.assert_array_equal(cloud.points_m, published.astype(np.float64))
    assert cloud.colors_rgb is not None
    assert cloud.frame_id == "head_camera_rgb_optical_frame"
