"""The fused surface of a scan: depth frames with known camera poses into a TSDF (Open3D), its triangle mesh.

Fusing the demo's survey (3.25 M triangles, simplified to 1/6) takes about a minute on two cores, and Open3D holds
Python's global interpreter lock through its longest calls (the quadric simplification alone ~60 s): run in the
app's process, it would freeze the web server and every other thread for that long. :func:`fused_mesh` therefore
runs :func:`tsdf_mesh` in a child Python process (``python -m app.world.tsdf``), the same code on the same arrays,
and waits for it with the lock free.
"""

from __future__ import annotations

import atexit
import os
import pickle
import subprocess
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import numpy.typing as npt
import open3d as o3d

from app.exceptions import CloudError, InputError

FloatArray = npt.NDArray[np.float64]

DECIMATE_ABOVE_TRIANGLES = 1_000_000
"""A fused mesh with more triangles is simplified (quadric error, Garland and Heckbert) to 1/:data:`DECIMATE_FACTOR`."""
DECIMATE_FACTOR = 6
"""The demo's survey with 2 mm voxels fuses 3.25 M triangles, mostly on flat floor and table: at 1/6 its ray casting
structures rebuild from the cache in a third of the time and the lit fraction next to the box and the mug is as
close to the exact meshes (5 mm: −0.045 against −0.051 before; the quadrics average the noise on flat faces)."""


FLOATER_MAX_EXTENT_M = 0.01
"""A piece of the fused mesh connected to nothing and smaller than this in every direction is dropped [m]."""


def _without_floaters(
    mesh: o3d.geometry.TriangleMesh, *, min_extent_m: float
) -> tuple[FloatArray, npt.NDArray[np.int32]]:
    """Vertices and the triangles of the mesh's connected pieces at least ``min_extent_m`` across in some direction.

    With a truncation near the sensor's noise (3 mm on the demo's 8 frames per view), the noise leaves sign flips in
    the distance field a few millimetres behind a surface: blobs and sheets under the table top (127 pieces of at
    most 1 cm over the demo table, 4–13 mm below its top). A table point the surface samples put among them
    (their height noisy too) starts its rays between two sheets and came out unlit (0 J/m², 12 such points): a
    false shadow that cost a shadow pass each. A real object under 1 cm in every direction is below what the
    sensor resolves at 1–1.5 m (3 mm noise per frame, 2 mm pixels); space no ray passed stays solid anyway.
    """
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.triangles, dtype=np.int32)
    cl, n, _ = mesh.cluster_connected_triangles()
    label = np.asarray(cl, dtype=np.int64)
    if len(n) <= 1:
        return v, f
    corners = v[f]
    lo = np.full((len(n), 3), np.inf)
    hi = np.full((len(n), 3), -np.inf)
    np.minimum.at(lo, label, corners.min(axis=1))
    np.maximum.at(hi, label, corners.max(axis=1))
    keep = (hi - lo).max(axis=1) >= min_extent_m
    return v, f[keep[label]]


def tsdf_mesh(
    depth_images_m: Sequence[npt.NDArray[np.float32]],
    K: FloatArray,
    Ts_world_camera: FloatArray,
    *,
    voxel_m: float = 0.004,
    trunc_m: float = 0.010,
    max_depth_m: float = 2.5,
) -> tuple[FloatArray, npt.NDArray[np.int32]]:
    """Fuse depth frames with known camera poses into a TSDF (Open3D) and extract its triangle mesh.

    Args:
        depth_images_m: One depth image per view, shape (H, W) [m], 0 where missing.
        K: Intrinsics shared by the views, shape (3, 3) [px].
        Ts_world_camera: Optical-frame poses, shape (V, 4, 4).
        voxel_m: TSDF voxel edge [m].
        trunc_m: Truncation distance of the signed distance [m]. With views from around an object (the demo's
            survey) a face seen by one view at grazing incidence is behind another's within the truncation, and
            space just past an edge lies behind the face a far view saw: the faces stand out and the box's top
            edge gets a lip. With one frame per view (its noise not averaged) 10 mm was the least that kept the
            mug's 12 mm handle whole (at 6 mm it got holes: a foot beside it 0.19 brighter than the exact meshes),
            and table points 5 mm from the walls came out up to 0.20 darker than the exact meshes. With 8 frames
            per view, 2 mm voxels and 3 mm: 0.045, the handle whole (docs/world.md, "Mesh occluder").
        max_depth_m: Returns farther than this are ignored [m].

    Returns:
        Vertices (P, 3) [m] and triangles (F, 3), world frame, each triangle's normal facing free space.
    """
    Ts = np.asarray(Ts_world_camera, dtype=np.float64).reshape(-1, 4, 4)
    if len(depth_images_m) != len(Ts) or len(Ts) == 0:
        raise InputError(f"need one camera pose per depth image; got {len(depth_images_m)} images, {len(Ts)} poses")
    res = 8
    grid = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight"),
        attr_dtypes=(o3d.core.float32, o3d.core.float32),
        attr_channels=((1), (1)),  # pyright: ignore[reportArgumentType]
        voxel_size=voxel_m,
        block_resolution=res,
        block_count=200_000,
    )
    K_t = o3d.core.Tensor(np.asarray(K, dtype=np.float64))  # pyright: ignore[reportCallIssue]
    mult = trunc_m / voxel_m
    in_range = [bool(np.any((d > 0) & (d < max_depth_m))) for d in depth_images_m]
    if not any(in_range):
        raise CloudError(
            f"the {len(in_range)} depth frames fused into an empty surface: none has a return nearer than "
            f"{max_depth_m:g} m (a return must be > 0 and < {max_depth_m:g} m)"
        )
    for depth, T, seen in zip(depth_images_m, Ts, in_range, strict=True):
        if not seen:  # a frame with nothing in range adds nothing (Open3D refuses it)
            continue
        image = o3d.t.geometry.Image(o3d.core.Tensor(np.ascontiguousarray(depth, dtype=np.float32)))  # pyright: ignore[reportCallIssue]
        E = o3d.core.Tensor(np.linalg.inv(T))  # pyright: ignore[reportCallIssue]
        blocks = grid.compute_unique_block_coordinates(image, K_t, E, 1.0, max_depth_m, trunc_voxel_multiplier=mult)
        grid.integrate(blocks, image, K_t, E, 1.0, max_depth_m, mult)
    mesh = grid.extract_triangle_mesh(weight_threshold=0.5).to_legacy()
    if len(mesh.triangles) > DECIMATE_ABOVE_TRIANGLES:
        mesh = mesh.simplify_quadric_decimation(len(mesh.triangles) // DECIMATE_FACTOR)
    v, f = _without_floaters(mesh, min_extent_m=FLOATER_MAX_EXTENT_M)
    if f.shape[0] == 0:
        raise CloudError("the depth frames fused into an empty surface (no returns within range?)")
    return v, _facing_cameras(v, f, Ts[:, :3, 3])


def _facing_cameras(v: FloatArray, f: npt.NDArray[np.int32], eyes_m: FloatArray) -> npt.NDArray[np.int32]:
    """The triangles wound so that their normals face the cameras (the side that was seen is free space).

    The TSDF's winding is consistent: one vote over all triangles, each towards its nearest camera (with
    cameras round the objects a mean position stands inside them).
    """
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    centres = v[f].mean(axis=1)
    eyes = np.asarray(eyes_m, dtype=np.float64).reshape(-1, 3)
    nearest = np.argmin(np.stack([np.linalg.norm(centres - e, axis=1) for e in eyes]), axis=0)
    to_eye = eyes[nearest] - centres
    if float(np.sum(np.einsum("ij,ij->i", n, to_eye) > 0)) < 0.5 * f.shape[0]:
        f = f[:, ::-1].copy()
    return np.ascontiguousarray(f)


_CHILDREN: set[subprocess.Popen[bytes]] = set()
_CHILDREN_LOCK = threading.Lock()


@atexit.register
def _kill_children() -> None:  # a daemon thread's fusion does not outlive the app
    with _CHILDREN_LOCK:
        for proc in _CHILDREN:
            proc.kill()


def fused_mesh(
    depth_images_m: Sequence[npt.NDArray[np.float32]],
    K: FloatArray,
    Ts_world_camera: FloatArray,
    *,
    voxel_m: float,
    trunc_m: float,
    max_depth_m: float,
) -> tuple[FloatArray, npt.NDArray[np.int32]]:
    """:func:`tsdf_mesh` computed in a child Python process, so that this process's threads run meanwhile.

    The child gets the arguments pickled on its stdin and answers on its stdout; it runs in a session of its own
    (Ctrl-C goes to this process, which then kills it) and is killed when this process exits. Errors raised in
    the child (an :class:`~app.exceptions.InputError`, a :class:`~app.exceptions.CloudError`) are raised here.
    """
    payload = pickle.dumps(
        (
            [np.ascontiguousarray(d, dtype=np.float32) for d in depth_images_m],
            np.asarray(K, dtype=np.float64),
            np.asarray(Ts_world_camera, dtype=np.float64),
            {"voxel_m": voxel_m, "trunc_m": trunc_m, "max_depth_m": max_depth_m},
        ),
        protocol=pickle.HIGHEST_PROTOCOL,
    )
    root = str(Path(__file__).resolve().parents[2])  # the folder holding the ``app`` package
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p))
    with subprocess.Popen(  # this interpreter, this module; its pipes are closed on the way out
        [sys.executable, "-m", "app.world.tsdf"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        start_new_session=True,
    ) as proc:
        with _CHILDREN_LOCK:
            _CHILDREN.add(proc)
        try:
            out, err = proc.communicate(payload)
        finally:
            if proc.poll() is None:  # Ctrl-C (or any error) while waiting
                proc.kill()
                proc.wait()
            with _CHILDREN_LOCK:
                _CHILDREN.discard(proc)
    try:
        ok, value = pickle.loads(out)  # our own child's answer
    except Exception as exc:
        text = err.decode(errors="replace").strip().splitlines()
        raise RuntimeError(
            f"the TSDF fusion's child process exited with code {proc.returncode} without a result"
            + (f": {text[-1]}" if text else "")
        ) from exc
    if not ok:
        raise value
    return value


def _child_main() -> None:
    """``python -m app.world.tsdf``: arguments from stdin, ``(True, mesh)`` or ``(False, error)`` to stdout."""
    if sys.platform.startswith("linux"):  # killed with its parent, even a parent killed without a word (SIGKILL)
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    answer = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)  # anything printed (Open3D's warnings) goes to stderr, not into the answer
    depth_images_m, K, Ts, kwargs = pickle.load(sys.stdin.buffer)  # our parent's arguments
    try:
        result = (True, tsdf_mesh(depth_images_m, K, Ts, **kwargs))
    except Exception as exc:  # handed to the parent, which raises it
        result = (False, exc)
    pickle.dump(result, answer, protocol=pickle.HIGHEST_PROTOCOL)
    answer.close()


if __name__ == "__main__":
    _child_main()
