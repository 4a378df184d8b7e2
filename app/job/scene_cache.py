"""A disk cache of what a scene's first plan would build: the demo scan and the mesh occluder, by content hash.

``uvbot plan --scene demo`` in a fresh process spent most of its time building the same things every run:
the simulated scan (ray casting the demo room, ~2 s), the mesh occluder (a TSDF of the depth frames and the
carved space, 5–12 s) and the occluder's per-point horizons (~10 s for the demo table's surface points). They
are pure functions of their inputs, so they are kept on disk under a key that hashes every input: the
arrays themselves (depth frames, intrinsics, camera poses), the seed, and the source of the code that builds
them (``app/world``, the kinematics and the URDF) and the library versions — an edit anywhere in that code, by
anyone, makes a new key. A cache that cannot be read or written is ignored (the scene is built as before).

Where: ``$UVBOT_CACHE_DIR``, else ``<$UVBOT_DATA_DIR>/cache`` when that is set (the tests' temporary data
dir), else the platform's user cache dir (``~/.cache/uvbot``). ``UVBOT_CACHE_DIR=off`` turns it off.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import tempfile
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

if TYPE_CHECKING:
    from app.world.mesh_occluder import MeshOccluder

CACHE_DIR_ENV = "UVBOT_CACHE_DIR"
FORMAT = "1"
"""Bumped when what is stored changes."""
_APP = Path(__file__).resolve().parents[1]
_CODE = ("world", "robot/kinematics.py", "robot/fetch.py", "job/scene.py", "job/scene_cache.py")
"""The code (under ``app/``) whose output is cached: its source is part of every key."""
_LIBRARIES = ("numpy", "open3d", "scipy", "trimesh", "numba")


def cache_dir() -> Path | None:
    """The cache's directory, or None when it is turned off."""
    env = os.environ.get(CACHE_DIR_ENV)
    if env is not None:
        return None if env.strip().lower() in ("", "off", "0", "none") else Path(env)
    data = os.environ.get("UVBOT_DATA_DIR")
    if data:
        return Path(data) / "cache"
    from platformdirs import user_cache_path

    return user_cache_path("uvbot")


@functools.cache
def code_hash() -> str:
    """A hash of the source that builds the cached objects, and of the numeric libraries' versions."""
    h = hashlib.blake2b(FORMAT.encode(), digest_size=16)
    files: list[Path] = []
    for rel in _CODE:
        p = _APP / rel
        files += sorted(p.rglob("*.py")) if p.is_dir() else [p]
    urdf = _APP.parent / "assets" / "fetch_urdf"
    if urdf.is_dir():
        files += sorted(q for q in urdf.rglob("*") if q.suffix in (".urdf", ".xacro", ".yaml"))
    for f in files:
        h.update(str(f.relative_to(_APP.parent)).encode())
        h.update(f.read_bytes())
    for lib in _LIBRARIES:
        with contextlib.suppress(metadata.PackageNotFoundError):
            h.update(f"{lib}={metadata.version(lib)}".encode())
    return h.hexdigest()


def key_of(kind: str, *parts: object) -> str:
    """A cache key: the kind, the code hash and every part (arrays by their dtype, shape and bytes)."""
    h = hashlib.blake2b(f"{kind}:{code_hash()}".encode(), digest_size=20)
    for part in parts:
        if isinstance(part, np.ndarray):
            a = np.ascontiguousarray(part)
            h.update(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes())
        else:
            h.update(repr(part).encode())
    return f"{kind}-{h.hexdigest()}"


def load(key: str) -> dict[str, npt.NDArray[Any]] | None:
    """The arrays stored under ``key``, or None (no cache, not there, unreadable)."""
    d = cache_dir()
    if d is None:
        return None
    try:
        with np.load(d / f"{key}.npz", allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError, EOFError):
        return None


def has(key: str) -> bool:
    """Whether something is stored under ``key`` (a cache turned off holds nothing)."""
    d = cache_dir()
    return d is not None and (d / f"{key}.npz").is_file()


def store(key: str, arrays: dict[str, npt.ArrayLike]) -> None:
    """Store arrays under ``key`` (written aside, then renamed in: readers never see half a file)."""
    d = cache_dir()
    if d is None:
        return
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=d, prefix=f".{key}.", suffix=".npz")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)  # pyright: ignore[reportArgumentType]
        os.replace(tmp, d / f"{key}.npz")
    except OSError:
        with contextlib.suppress(OSError, UnboundLocalError):
            os.unlink(tmp)  # pyright: ignore[reportPossiblyUnboundVariable]


def occluder_arrays(occ: MeshOccluder) -> dict[str, npt.ArrayLike] | None:
    """What rebuilds a mesh occluder: every argument of its constructor, read from its attribute of that name.

    A tuple-valued argument is stored part by part (``arg_<name>__<i>``). None when an argument has no such
    attribute (the occluder cannot be described this way; it is not cached). With the
    arguments, a fingerprint: the exact shadow test (``visible_exact``, which keeps no state) of a fixed set of
    pairs, which the rebuilt occluder must reproduce.
    """
    import inspect

    out: dict[str, npt.ArrayLike] = {}
    for name, param in list(inspect.signature(type(occ).__init__).parameters.items())[1:]:
        if param.kind in (param.VAR_POSITIONAL, param.VAR_KEYWORD):
            return None
        if not hasattr(occ, name):
            return None
        value = getattr(occ, name)
        if value is None:
            continue
        parts = enumerate(value) if isinstance(value, tuple) else ()
        named = {f"arg_{name}__{i}": v for i, v in parts} or {f"arg_{name}": value}
        for key, v in named.items():
            a = np.asarray(v)
            if a.dtype == object:
                return None
            out[key] = a
    out["fingerprint"] = _fingerprint(occ)
    return out


def occluder_from_arrays(a: dict[str, npt.NDArray[Any]]) -> MeshOccluder | None:
    """The mesh occluder :func:`occluder_arrays` described (its ray scenes built again); None if it differs."""
    from app.world.mesh_occluder import MeshOccluder

    args: dict[str, Any] = {}
    parts: dict[str, dict[int, Any]] = {}
    for key, value in a.items():
        if key.startswith("arg_"):
            name, _, i = key[4:].partition("__")
            v = value.item() if value.ndim == 0 else value
            if i:
                parts.setdefault(name, {})[int(i)] = v
            else:
                args[name] = v
    for name, by_index in parts.items():
        args[name] = tuple(by_index[i] for i in range(len(by_index)))
    occ = MeshOccluder(**args)
    return occ if np.array_equal(_fingerprint(occ), a["fingerprint"]) else None


def _fingerprint(occ: MeshOccluder) -> npt.NDArray[np.bool_]:
    """The exact shadow test of 64 lamp positions × 64 mesh vertices (a fixed choice), shape (64, 64)."""
    v = np.asarray(occ.vertices_m)
    pts = v[np.linspace(0, v.shape[0] - 1, 64).astype(np.int64)]
    lamps = pts[::-1] + np.array([0.0, 0.0, 0.35])
    return occ.visible_exact(lamps, pts)


_TABLE = ("_keys", "_starts", "_horizons")
"""MeshOccluder's per-point table (point keys, ray starts with normals, horizons): pure functions of each point
and the mesh. Read and restored here until app/world offers it publicly; its blocker memory (which only
saves ray casts, and depends on the order of earlier queries) is not stored: it starts empty, as in a new
occluder, so a cached run gives the same numbers as a fresh one."""


def table_rows(occ: object) -> int:
    """How many points the occluder's table holds (0 when it has none of the expected form)."""
    keys = getattr(occ, "_keys", None)
    return int(keys.size) if isinstance(keys, np.ndarray) else 0


def table_arrays(occ: object) -> dict[str, npt.ArrayLike] | None:
    """The occluder's per-point table, or None when it has not the expected form."""
    got = {name: getattr(occ, name, None) for name in _TABLE}
    if not all(isinstance(v, np.ndarray) for v in got.values()):
        return None
    return {name.lstrip("_"): v for name, v in got.items() if v is not None}


def restore_table(occ: object, a: dict[str, npt.NDArray[Any]]) -> bool:
    """Put a stored table into a fresh occluder (blockers empty); False when the forms do not match."""
    current = {name: getattr(occ, name, None) for name in (*_TABLE, "_blockers")}
    if not all(isinstance(v, np.ndarray) for v in current.values()) or table_rows(occ) != 0:
        return False
    keys, starts, horizons = a["keys"], a["starts"], a["horizons"]
    n = keys.shape[0]
    ok = (
        keys.dtype == current["_keys"].dtype  # pyright: ignore[reportOptionalMemberAccess]
        and starts.dtype == current["_starts"].dtype  # pyright: ignore[reportOptionalMemberAccess]
        and horizons.dtype == current["_horizons"].dtype  # pyright: ignore[reportOptionalMemberAccess]
        and starts.shape[1:] == current["_starts"].shape[1:]  # pyright: ignore[reportOptionalMemberAccess]
        and horizons.shape[1:] == current["_horizons"].shape[1:]  # pyright: ignore[reportOptionalMemberAccess]
        and starts.shape[0] == horizons.shape[0] == n
        and bool(np.all(np.diff(keys) > 0))
    )
    if not ok:
        return False
    occ._keys, occ._starts, occ._horizons = keys, starts, horizons  # type: ignore[attr-defined]
    occ._blockers = np.full(n, -1, dtype=current["_blockers"].dtype)  # type: ignore[attr-defined, union-attr]
    return True
