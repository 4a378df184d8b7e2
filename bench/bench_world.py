"""Benchmark of the world model: voxel model from a 640×480 cloud, and 3D dose accumulation with occlusion.

Prints one JSON object. Rates per wall-clock second and per CPU second (``time.process_time``, all threads:
less sensitive to other processes on a shared machine); the 1-minute load average at start and end.
Targets (issue 4): world model from a 640×480 cloud < 1 s; 3D accumulation for
50 000 surface points ≥ 2 000 lamp samples/s. Lamp samples are 2 mm apart along lanes 0.30 m above the
demo table (one integration sub-step each), over the mug and the box, so the occluder has work to do.
"""

from __future__ import annotations

import json
import os
import time

import numba
import numpy as np

from app.dose.accumulator import DoseAccumulator
from app.dose.surface import SurfaceSamples
from app.formats.lamp_files import load_lamp
from app.planning.region import make_region
from app.planning.surface_samples_3d import surface_samples_on_cloud
from app.world.demo_scene import build_demo_scene
from app.world.depth_camera import (
    DepthCameraParams,
    T_world_camera_from_pan_tilt,
    render_depth,
    scan_frames,
    scan_scene,
)
from app.world.mesh_occluder import MeshOccluder, depth_image_from_points, occluder_from_depth
from app.world.occluder import VoxelOccluder
from app.world.voxel_model import VoxelModel

N_POINTS = 50_000


def _best_of(fn, repeats: int = 3) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _lanes() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ys = np.arange(-0.55, 0.55, 0.002)
    pos = np.vstack(
        [
            np.c_[np.full_like(ys, x), ys if i % 2 == 0 else ys[::-1], np.full_like(ys, 1.02)]
            for i, x in enumerate((0.62, 0.70, 0.78))
        ]
    )
    times = np.arange(pos.shape[0]) * 0.02  # 0.1 m/s
    axes = np.tile([0.0, 0.0, -1.0], (pos.shape[0], 1))
    return times, pos, axes


def _demo_mesh_rates(scene, K, run, cpu_rates: dict[str, float]) -> dict[str, dict[str, float]]:
    """Rates of the mesh occluder of the demo's own scans: the start pose alone, and the survey round the table.

    Each view held for the demo's frames per view, as ``load_scene("demo")`` scans (``held_view_depth_images``).

    (app/job/scene.py; issue 13: less space left unseen, so fewer solid voxels.)
    """
    from app.job.scene import DEMO_SURVEY_POSES, demo_camera_poses, held_view_depth_images
    from app.robot.kinematics import FetchKinematics

    demo_rates: dict[str, dict[str, float]] = {}
    for name, survey in (("start_pose", DEMO_SURVEY_POSES[:1]), ("survey", DEMO_SURVEY_POSES)):
        Ts_views = demo_camera_poses(FetchKinematics(), survey)
        depths_demo, Ts_demo = held_view_depth_images(scene, Ts_views, K, scan_frames(scene, Ts_views, seed=0))
        c0 = time.process_time()
        occ_demo = occluder_from_depth(depths_demo, K, Ts_demo)
        build_cpu = time.process_time() - c0
        run(occ_demo)
        rate = max(run(occ_demo, f"mesh_{name}") for _ in range(2))
        demo_rates[name] = {
            "views": len(Ts_views),
            "frames": len(Ts_demo),
            "triangles": occ_demo.triangle_count,
            "build_cpu_s": round(build_cpu, 2),
            "solid_voxels": int(occ_demo.solid_voxels[0].sum()),
            "solid_boxes": int(occ_demo.solid_boxes_m.shape[0]),
            "samples_per_s": round(rate, 1),
            "samples_per_cpu_s": round(cpu_rates[f"mesh_{name}"], 1),
            "pairs_cast_fraction": round(occ_demo.pairs_cast / max(occ_demo.pairs_total, 1), 4),
        }
    return demo_rates


def main() -> None:
    scene = build_demo_scene()
    frame = render_depth(scene, T_world_camera_from_pan_tilt(), seed=0)
    points = frame.cloud_world().points_m
    VoxelModel.from_points(points[:1000])  # warm up numba and numpy
    build_s = _best_of(lambda: VoxelModel.from_points(points))
    model = VoxelModel.from_points(points)
    occluder_s = _best_of(lambda: VoxelOccluder(model))
    ray_scene_s = _best_of(lambda: VoxelOccluder(model, ray_caster="embree")._ray_scene())

    Ts = [T_world_camera_from_pan_tilt(pan_rad=a) for a in (-0.5, 0.0, 0.5)]
    cloud = scan_scene(scene, Ts, seed=0)
    corners = scene.table_top_corners_m + np.array([[1, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0]]) * 0.02
    t0 = time.perf_counter()
    surf = surface_samples_on_cloud(cloud, make_region(corners), voxel_m=0.0045, viewpoint_m=Ts[1][:3, 3])
    samples_s = time.perf_counter() - t0
    keep = np.random.default_rng(0).choice(surf.count, min(N_POINTS, surf.count), replace=False)
    surf = SurfaceSamples(points_m=surf.points_m[keep], normals=surf.normals[keep], area_m2=surf.area_m2[keep])
    world = VoxelModel.from_points(cloud.points_m)
    occ = VoxelOccluder(world, ray_caster="grid")
    lamp = load_lamp("seed-flashlight")
    times, pos, axes = _lanes()

    cpu_rates: dict[str, float] = {}

    def run(occluder: VoxelOccluder | MeshOccluder | None, name: str = "") -> float:
        """Lamp samples per wall-clock second; per CPU second (all threads, time.process_time) kept by name."""
        acc = DoseAccumulator(lamp, surf, occluder=occluder)
        t0, c0 = time.perf_counter(), time.process_time()
        acc.add_samples(times, pos, axes)
        rate_cpu = pos.shape[0] / (time.process_time() - c0)
        if name:
            cpu_rates[name] = max(cpu_rates.get(name, 0.0), rate_cpu)
        return pos.shape[0] / (time.perf_counter() - t0)

    run(occ)  # compile, and fill the occluder's column cache
    rate_open = max(run(None, "open") for _ in range(2))
    rate_occ = max(run(occ, "voxel") for _ in range(2))
    embree = VoxelOccluder(world, ray_caster="embree")
    run(embree)
    rate_embree = max(run(embree) for _ in range(2))

    # The mesh occluder (issue 13) of the same three frames: TSDF + carved space, Embree.
    K = DepthCameraParams().K
    frames = scan_frames(scene, Ts, seed=0)
    depths = [depth_image_from_points(f.points_camera_m.reshape(-1, 3), K, f.depth_m.shape) for f in frames]
    t0, c0 = time.perf_counter(), time.process_time()
    mesh = occluder_from_depth(depths, K, np.stack(Ts))
    mesh_build_s, mesh_build_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    run(mesh)
    rate_mesh = max(run(mesh, "mesh") for _ in range(2))

    demo_rates = _demo_mesh_rates(scene, K, run, cpu_rates)

    # The occluder alone: pairs per second over the candidates of one chunk of 24 sub-steps.
    lamps = pos[400:424]
    near = surf.points_m[np.linalg.norm(surf.points_m[:, :2] - lamps[12, :2], axis=1) < 0.2]
    pair_s = _best_of(lambda: occ.visible(lamps, near))
    exact_s = _best_of(lambda: occ.visible_exact(lamps, near))

    out = {
        "name": "bench_world",
        "cpu_count": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
        "numba_threads": numba.get_num_threads(),
        "cloud_points_640x480": int(points.shape[0]),
        "voxel_model_build_s": round(build_s, 4),
        "occluder_build_s": round(occluder_s, 4),
        "world_model_total_s": round(build_s + occluder_s, 4),
        "world_model_target_s": 1.0,
        "world_model_pass": build_s + occluder_s < 1.0,
        "embree_ray_scene_build_s": round(ray_scene_s, 4),
        "surface_points": int(surf.count),
        "surface_samples_build_s": round(samples_s, 3),
        "lamp_samples": int(pos.shape[0]),
        "samples_per_s_no_occluder": round(rate_open, 1),
        "samples_per_s_with_occluder": round(rate_occ, 1),
        "samples_per_s_with_occluder_embree": round(rate_embree, 1),
        "samples_per_s_target": 2000,
        "accumulation_pass": rate_occ >= 2000,
        "mesh_occluder_build_s": round(mesh_build_s, 2),
        "mesh_occluder_build_cpu_s": round(mesh_build_cpu_s, 2),
        "mesh_occluder_solid_boxes": int(mesh.solid_boxes_m.shape[0]),
        "mesh_occluder_triangles": mesh.triangle_count,
        "samples_per_s_with_mesh_occluder": round(rate_mesh, 1),
        "samples_per_cpu_s_no_occluder": round(cpu_rates["open"], 1),
        "samples_per_cpu_s_with_occluder": round(cpu_rates["voxel"], 1),
        "samples_per_cpu_s_with_mesh_occluder": round(cpu_rates["mesh"], 1),
        "load_avg_1min_end": os.getloadavg()[0],
        "mesh_occluder_pairs_cast_fraction": round(mesh.pairs_cast / max(mesh.pairs_total, 1), 4),
        "accumulation_mesh_pass": rate_mesh >= 2000,
        "mesh_occluder_demo_start_pose": demo_rates["start_pose"],
        "mesh_occluder_demo_survey": demo_rates["survey"],
        "occluder_pairs_per_s": round(lamps.shape[0] * near.shape[0] / pair_s),
        "occluder_pairs_per_s_walk_all": round(lamps.shape[0] * near.shape[0] / exact_s),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
