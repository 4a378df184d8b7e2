"""The TSDF fusion runs in a child process (the app's threads run meanwhile), and one occluder build is shared."""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from app.exceptions import CloudError, InputError
from app.job.scene import Scene
from app.world import tsdf
from app.world.cloud import Cloud
from app.world.mesh_occluder import MeshOccluder
from app.world.tsdf import fused_mesh, tsdf_mesh

K = np.array([[525.0, 0.0, 319.5], [0.0, 525.0, 239.5], [0.0, 0.0, 1.0]])
"""A Kinect-like 640 × 480 camera [px]."""


def _wall_and_box() -> tuple[list[np.ndarray], np.ndarray]:
    """Four views 2 cm apart of a slanted wall 1 m away with a box face 0.8 m away in front of it."""
    vv, uu = np.mgrid[0:480, 0:640]
    depth = (1.0 + 0.0003 * (uu - 320)).astype(np.float32)
    depth[(abs(uu - 320) < 80) & (abs(vv - 240) < 60)] = 0.8
    Ts = np.tile(np.eye(4), (4, 1, 1))
    Ts[:, 0, 3] = 0.02 * np.arange(4)
    return [depth] * 4, Ts


def _longest_stall_s(fn: Callable[[], object]) -> tuple[float, object]:
    """Run ``fn`` while another thread ticks every 5 ms: the longest time between two ticks [s], and fn's result."""
    gaps_s: list[float] = []
    stop = threading.Event()

    def tick() -> None:
        last = time.perf_counter()
        while not stop.is_set():
            time.sleep(0.005)
            now = time.perf_counter()
            gaps_s.append(now - last)
            last = now

    ticker = threading.Thread(target=tick, daemon=True)
    ticker.start()
    try:
        result = fn()
    finally:
        stop.set()
        ticker.join()
    return max(gaps_s), result


def _sorted_rows(a: np.ndarray) -> np.ndarray:
    return a[np.lexsort(a.T[::-1])]


def test_fusion_in_a_child_leaves_this_process_running() -> None:
    """Fused in the child, the scan stalls another thread of this process < 0.2 s; the mesh is the same.

    Fused here, Open3D holds the GIL for seconds (the ticking thread stalls 1.8–2.0 s on this scan). Same mesh:
    the same vertices and triangle count (Open3D's threads order the vertices differently from run to run).
    """
    depth, Ts = _wall_and_box()
    settings = {"voxel_m": 0.002, "trunc_m": 0.006, "max_depth_m": 2.5}
    stall_here_s, (v_here, f_here) = _longest_stall_s(lambda: tsdf_mesh(depth, K, Ts, **settings))  # type: ignore[misc]
    assert stall_here_s > 0.5, "fused in this process the scan should stall other threads (else this shows nothing)"
    stall_child_s, (v_child, f_child) = _longest_stall_s(lambda: fused_mesh(depth, K, Ts, **settings))  # type: ignore[misc]
    assert stall_child_s < 0.2
    assert f_child.shape == f_here.shape
    np.testing.assert_allclose(_sorted_rows(v_child), _sorted_rows(v_here), atol=1e-9)
    # the wall's and the box face's depths come back: 0.8 m and 1 m ± the slant over the image (± 0.1 m)
    assert np.isclose(v_child[:, 2].min(), 0.8, atol=0.01)
    assert 0.88 < v_child[:, 2].max() < 1.11


def test_errors_in_the_child_are_raised_here() -> None:
    """A pose count that does not match the images, and frames with no return in range, name what is wrong."""
    depth, Ts = _wall_and_box()
    with pytest.raises(InputError, match="got 4 images, 3 poses"):
        fused_mesh(depth, K, Ts[:3], voxel_m=0.004, trunc_m=0.01, max_depth_m=2.5)
    with pytest.raises(CloudError, match=r"none has a return nearer than 0\.5 m"):
        fused_mesh(depth, K, Ts, voxel_m=0.004, trunc_m=0.01, max_depth_m=0.5)  # everything beyond 0.5 m


def test_ctrl_c_while_fusing_stops_the_child() -> None:
    """Ctrl-C (SIGINT to this process) during a fusion interrupts the wait at once and kills the child."""
    depth, Ts = _wall_and_box()
    children: list[int] = []

    def interrupt() -> None:
        while not tsdf._CHILDREN:  # the child has started
            time.sleep(0.01)
        children.extend(p.pid for p in tsdf._CHILDREN)
        time.sleep(1.0)  # well inside the child's ~4 s of work
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=interrupt, daemon=True).start()
    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        fused_mesh(depth * 2, K, np.concatenate([Ts, Ts]), voxel_m=0.002, trunc_m=0.006, max_depth_m=2.5)
    assert time.perf_counter() - t0 < 3.0
    assert len(children) == 1
    assert not tsdf._CHILDREN
    with pytest.raises(ProcessLookupError):  # killed and reaped
        os.kill(children[0], 0)


def test_two_threads_asking_for_the_occluder_share_one_build(monkeypatch: pytest.MonkeyPatch) -> None:
    """The web app's warm-up and its plan made ahead ask at once: one build runs, both get its occluder."""
    builds: list[int] = []

    def slow_build(self: Scene) -> object:
        builds.append(1)
        time.sleep(0.3)
        return object()

    monkeypatch.setattr(Scene, "_build_occluder", slow_build)
    scene = Scene(name="cloud", cloud=Cloud(points_m=np.zeros((1, 3))))
    got: list[object] = []
    threads = [threading.Thread(target=lambda: got.append(scene.occluder)) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(builds) == 1
    assert len(got) == 3
    assert got[0] is got[1] is got[2]


def test_a_scan_not_on_disk_says_its_occluder_build_is_pending(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Frames not in the disk cache: pending (the page says the first plan builds it); once built, not."""
    monkeypatch.setenv("UVBOT_CACHE_DIR", str(tmp_path))
    depth, Ts = _wall_and_box()
    vv, uu = np.mgrid[0:480:8, 0:640:8]
    z = depth[0][vv, uu].astype(np.float64).ravel()
    points = np.stack([(uu.ravel() - K[0, 2]) / K[0, 0] * z, (vv.ravel() - K[1, 2]) / K[1, 1] * z, z], axis=1)
    scene = Scene(
        name="wall", cloud=Cloud(points_m=points), depth_images_m=tuple(depth), camera_K=K, Ts_world_camera=Ts
    )
    assert scene.occluder_build_pending()
    assert isinstance(scene.occluder, MeshOccluder)
    assert scene.occluder.triangle_count > 0
    assert not scene.occluder_build_pending()
    again = Scene(
        name="wall", cloud=Cloud(points_m=points), depth_images_m=tuple(depth), camera_K=K, Ts_world_camera=Ts
    )
    assert not again.occluder_build_pending()  # the same frames: on disk now
    assert not Scene(name="cloud", cloud=Cloud(points_m=points)).occluder_build_pending()  # voxels: nothing to fuse
