"""Where the sensor stood: one position, or the camera positions of a scan from several poses.

A normal estimated from points (PCA) has no sign; it is turned towards the sensor, the side the surface was
seen from. With one sensor position that is the side facing it. With cameras on several sides of an object
(a survey from around a table) no single position will do — a mean over the table stands inside the
objects, and the far side of a box faces away from the start pose — so each point is turned towards the
nearest camera that saw it: the one whose line of sight to the point is not cut by nearer points of the scan
(a z-buffer of the scan's points as seen from each camera).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from app.exceptions import InputError

FloatArray = npt.NDArray[np.float64]


def eyes_of(viewpoint_m: npt.ArrayLike) -> FloatArray:
    """The sensor positions as an array (V, 3) [m] from one position (3,) or several (V, 3)."""
    eyes = np.asarray(viewpoint_m, dtype=np.float64)
    if eyes.ndim not in (1, 2) or eyes.shape[-1] != 3 or eyes.size == 0 or not np.all(np.isfinite(eyes)):
        raise InputError(f"a viewpoint is a finite position (3,) or several (V, 3) [m]; got shape {eyes.shape}")
    return eyes.reshape(-1, 3)


def distinct_eyes(eyes_m: npt.ArrayLike, *, min_separation_m: float = 0.15) -> FloatArray:
    """The positions with those within ``min_separation_m`` of an earlier one dropped (head pans of one pose)."""
    eyes = eyes_of(eyes_m)
    keep: list[int] = []
    for i in range(eyes.shape[0]):
        if all(np.linalg.norm(eyes[i] - eyes[j]) >= min_separation_m for j in keep):
            keep.append(i)
    return eyes[keep]


def seen_from(
    points_m: npt.ArrayLike,
    eyes_m: npt.ArrayLike,
    scan_points_m: npt.ArrayLike,
    *,
    bin_rad: float = 0.008,
    tolerance_m: float = 0.015,
    tolerance_fraction: float = 0.02,
) -> npt.NDArray[np.bool_]:
    """Whether each eye sees each point: no scan point nearer along (about) the same line of sight.

    Per eye a z-buffer of the scan's points over directions (bins of ``bin_rad`` in azimuth and elevation):
    a point is seen when it is no farther than the nearest scan point of its bin plus a tolerance (noise, the
    bin's width on slanted surfaces). Grazing views near an object's edge may pass as seen.

    Args:
        points_m: Shape (K, 3) [m].
        eyes_m: Shape (V, 3) or (3,) [m].
        scan_points_m: The scan's points, shape (N, 3) [m] (non-finite rows skipped).
        bin_rad: Bin size of the z-buffer [rad].
        tolerance_m: Absolute depth tolerance [m].
        tolerance_fraction: Depth tolerance proportional to the distance.

    Returns:
        Shape (K, V).
    """
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    eyes = eyes_of(eyes_m)
    scan = np.asarray(scan_points_m, dtype=np.float64).reshape(-1, 3)
    scan = scan[np.all(np.isfinite(scan), axis=1)]
    n_az = int(np.ceil(2 * np.pi / bin_rad))

    def bins(q: FloatArray, eye: FloatArray) -> tuple[npt.NDArray[np.int64], FloatArray]:
        d = q - eye
        r = np.linalg.norm(d, axis=1)
        az = np.floor((np.arctan2(d[:, 1], d[:, 0]) + np.pi) / bin_rad).astype(np.int64) % n_az
        el = np.floor((np.arcsin(np.clip(d[:, 2] / np.maximum(r, 1e-12), -1, 1)) + np.pi / 2) / bin_rad)
        return el.astype(np.int64) * n_az + az, r

    out = np.ones((p.shape[0], eyes.shape[0]), dtype=bool)
    if scan.shape[0] == 0:
        return out
    for v, eye in enumerate(eyes):
        b_scan, r_scan = bins(scan, eye)
        order = np.argsort(b_scan, kind="stable")
        b_sorted = b_scan[order]
        starts = np.flatnonzero(np.r_[True, b_sorted[1:] != b_sorted[:-1]])
        uniq, nearest = b_sorted[starts], np.minimum.reduceat(r_scan[order], starts)
        b_p, r_p = bins(p, eye)
        i = np.minimum(np.searchsorted(uniq, b_p), uniq.size - 1)
        front = np.where(uniq[i] == b_p, nearest[i], np.inf)
        out[:, v] = r_p <= front + tolerance_m + tolerance_fraction * r_p
    return out


def toward_viewpoints(
    points_m: npt.ArrayLike, viewpoint_m: npt.ArrayLike, scan_points_m: npt.ArrayLike | None = None
) -> FloatArray:
    """Per point, the vector from it to the sensor position it was seen from, shape (K, 3) [m].

    One position: that one. Several: the nearest that sees the point (:func:`seen_from` against
    ``scan_points_m``, the scan's points; without them, or where none sees it, the nearest of all).
    """
    p = np.asarray(points_m, dtype=np.float64).reshape(-1, 3)
    eyes = eyes_of(viewpoint_m)
    if eyes.shape[0] > 1:
        eyes = distinct_eyes(eyes)
    if eyes.shape[0] == 1:
        return eyes[0] - p
    dist = np.linalg.norm(p[:, None, :] - eyes[None], axis=2)
    if scan_points_m is not None:
        seen = seen_from(p, eyes, scan_points_m)
        dist = np.where(seen | ~np.any(seen, axis=1, keepdims=True), dist, np.inf)
    return eyes[np.argmin(dist, axis=1)] - p


def normals_facing(
    points_m: npt.ArrayLike,
    normals: npt.ArrayLike,
    viewpoint_m: npt.ArrayLike,
    scan_points_m: npt.ArrayLike | None = None,
) -> FloatArray:
    """The normals, each negated where it faces away from the sensor position its point was seen from."""
    n = np.array(normals, dtype=np.float64).reshape(-1, 3)
    toward = toward_viewpoints(points_m, viewpoint_m, scan_points_m)
    n[np.einsum("ij,ij->i", n, toward) < 0] *= -1.0
    return n
