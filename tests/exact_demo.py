"""The demo scene's exact geometry (its true meshes) ray-cast by Embree: the independent truth for shadow tests."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from app.job.scene import Scene


def exact_raycasting_scene(scene: Scene) -> o3d.t.geometry.RaycastingScene:
    """The true table top, mug and box of the demo scene (not the camera's view of them)."""
    rc = o3d.t.geometry.RaycastingScene()
    for name in ("table_top", "mug", "box"):
        m = scene.demo.object(name).mesh  # type: ignore[union-attr]
        rc.add_triangles(
            o3d.core.Tensor(np.asarray(m.vertices, np.float32)),  # pyright: ignore[reportCallIssue]
            o3d.core.Tensor(np.asarray(m.faces, np.uint32)),  # pyright: ignore[reportCallIssue]
        )
    return rc
