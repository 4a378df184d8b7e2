"""numba, configured once for every compiled kernel of the app (beam model, voxel ray casting).

OpenMP first: it is thread-safe (the web app integrates in a worker thread while planning in another)
and always present with gcc's libgomp; an old TBB would only be tried, and warned about, after it.
Idle OpenMP threads sleep instead of spinning: on a busy machine (a web server, a browser, other jobs)
spinning threads cost more than they win. Both must be set before numba starts its thread pool.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba

numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]  # pyright: ignore[reportPrivateImportUsage, reportAttributeAccessIssue]

__all__ = ["numba", "parallel_thread_safe"]


def parallel_thread_safe() -> bool:
    """Whether compiled parallel kernels may be launched from two threads at once.

    OpenMP and TBB allow it; numba's own workqueue layer (the last resort, or NUMBA_THREADING_LAYER=workqueue)
    does not, and aborts the process: then a plan runs its parts in turn.
    """
    try:
        return numba.threading_layer() != "workqueue"  # pyright: ignore[reportPrivateImportUsage]
    except ValueError:  # no parallel kernel ran yet: the layer numba will pick, OpenMP first
        pass
    if str(numba.config.THREADING_LAYER).lower() == "workqueue":  # pyright: ignore[reportAttributeAccessIssue, reportPrivateImportUsage]
        return False
    try:
        from numba.np.ufunc import omppool  # noqa: F401  # pyright: ignore[reportAttributeAccessIssue]
    except ImportError:
        return False
    return True
