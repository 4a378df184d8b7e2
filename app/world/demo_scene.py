"""The built-in demo scene: a room with a table, a mug and a box on it, the Fetch in front of it."""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt
import trimesh

from app.exceptions import InputError

FloatArray = npt.NDArray[np.float64]


@dataclasses.dataclass(frozen=True, kw_only=True)
class SceneObject:
    """One rigid thing in the scene, as a triangle mesh in the world frame (the ground truth)."""

    name: str
    """Unique name, e.g. "table_top", "mug", "box"."""
    mesh: trimesh.Trimesh
    """Triangle mesh in the world frame [m]."""
    color_rgb: tuple[int, int, int]
    """Display colour (0–255), carried into the simulated cloud."""

    @property
    def bounds_m(self) -> FloatArray:
        """Axis-aligned bounding box, shape (2, 3): [min, max] corners [m]."""
        return np.asarray(self.mesh.bounds, dtype=np.float64)


@dataclasses.dataclass(frozen=True, kw_only=True)
class DemoSceneParams:
    """Dimensions of the demo room, table and objects (world frame = Fetch base frame at the start)."""

    table_size_m: tuple[float, float] = (0.6, 1.2)
    """Table top extent along x (depth) and y (long side) [m]."""
    table_height_m: float = 0.72
    """Height of the table's top surface above the floor [m]."""
    table_top_thickness_m: float = 0.03
    """Thickness of the top slab [m]."""
    table_near_edge_x_m: float = 0.45
    """x of the table's near long edge (the robot base is at the origin facing +x) [m]."""
    mug_xy_m: tuple[float, float] = (0.62, -0.25)
    """Mug centre on the table [m]."""
    mug_radius_m: float = 0.04
    """Outer radius of the mug [m]."""
    mug_height_m: float = 0.10
    """Mug height [m]."""
    box_xy_m: tuple[float, float] = (0.78, 0.22)
    """Box centre on the table [m]."""
    box_size_m: tuple[float, float, float] = (0.16, 0.10, 0.12)
    """Box extent along x, y, z [m]."""
    room_half_size_m: tuple[float, float] = (3.0, 2.5)
    """Half extent of the room's floor along x and y, centred at x = 0.5 m [m]."""
    wall_height_m: float = 2.4
    """Height of the room's walls [m]."""

    def __post_init__(self) -> None:
        """Validate the fields."""
        dx, dy = self.table_size_m
        if not (dx > 0 and dy > 0 and self.table_height_m > 0 and self.table_top_thickness_m > 0):
            raise InputError(
                f"table dimensions must be > 0 m; got size {self.table_size_m}, height {self.table_height_m}"
            )
        if not self.table_near_edge_x_m > 0:
            raise InputError(
                f"the table must be in front of the robot (near edge x > 0 m); got {self.table_near_edge_x_m}"
            )
        for name, (x, y), half in (
            ("mug", self.mug_xy_m, (self.mug_radius_m, self.mug_radius_m)),
            ("box", self.box_xy_m, (self.box_size_m[0] / 2, self.box_size_m[1] / 2)),
        ):
            x0 = self.table_near_edge_x_m
            if not (x0 + half[0] <= x <= x0 + dx - half[0] and -dy / 2 + half[1] <= y <= dy / 2 - half[1]):
                raise InputError(f"the {name} at ({x}, {y}) m does not stand fully on the table")


@dataclasses.dataclass(frozen=True, kw_only=True)
class DemoScene:
    """The ground truth of the demo scene: the objects' meshes and the table's geometry."""

    params: DemoSceneParams
    objects: tuple[SceneObject, ...]
    """Everything a depth camera can see (floor, walls, table, mug, box)."""

    @property
    def table_top_z_m(self) -> float:
        """Height of the table's top surface [m]."""
        return self.params.table_height_m

    @property
    def table_top_bounds_m(self) -> FloatArray:
        """The table's top slab as a box, shape (2, 3) [m]."""
        return self.object("table_top").bounds_m

    @property
    def table_top_corners_m(self) -> FloatArray:
        """The four corners of the table's top surface, counter-clockwise seen from above, shape (4, 3) [m]."""
        (x0, y0, _), (x1, y1, z) = self.table_top_bounds_m
        return np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])

    @property
    def obstacle_names(self) -> tuple[str, ...]:
        """Names of the objects the robot must not hit (all but floor and walls)."""
        return tuple(o.name for o in self.objects if not o.name.startswith(("floor", "wall")))

    def object(self, name: str) -> SceneObject:
        """The object called ``name``.

        Raises:
            InputError: No object has that name.
        """
        for o in self.objects:
            if o.name == name:
                return o
        raise InputError(f"no object '{name}' in the demo scene; objects: {[o.name for o in self.objects]}")

    def combined_mesh(self, names: tuple[str, ...] | None = None) -> trimesh.Trimesh:
        """All (or the named) objects' meshes merged into one, world frame."""
        chosen = self.objects if names is None else tuple(self.object(n) for n in names)
        return _merged([o.mesh for o in chosen])


def _merged(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Triangle meshes merged into one (trimesh types the result as any geometry)."""
    out = trimesh.util.concatenate(meshes)
    assert isinstance(out, trimesh.Trimesh)
    return out


def _box(center: tuple[float, float, float], extents: tuple[float, float, float]) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents, transform=trimesh.transformations.translation_matrix(center))


def _mug(p: DemoSceneParams) -> trimesh.Trimesh:
    x, y = p.mug_xy_m
    z0, r, h = p.table_height_m, p.mug_radius_m, p.mug_height_m
    wall, bottom = 0.005, 0.008
    shell = trimesh.creation.annulus(
        r_min=r - wall,
        r_max=r,
        height=h,
        sections=48,
        transform=trimesh.transformations.translation_matrix((x, y, z0 + h / 2)),
    )
    base = trimesh.creation.cylinder(
        radius=r - wall,
        height=bottom,
        sections=48,
        transform=trimesh.transformations.translation_matrix((x, y, z0 + bottom / 2)),
    )
    handle = _box((x, y - r - 0.015, z0 + h / 2), (0.012, 0.03, 0.06))
    return _merged([shell, base, handle])


def build_demo_scene(params: DemoSceneParams | None = None) -> DemoScene:
    """Build the demo room: floor, walls, a table (top slab and four legs), a mug and a box on it.

    The world frame is the Fetch base frame at the start: the base stands at the origin facing +x, the
    table's long side runs along y with its near edge ``table_near_edge_x_m`` in front of the base.

    Args:
        params: Dimensions; the defaults describe a 1.2 × 0.6 m table 0.72 m high.

    Returns:
        The scene's ground truth.
    """
    p = params or DemoSceneParams()
    dx, dy = p.table_size_m
    cx = p.table_near_edge_x_m + dx / 2
    zt, th = p.table_height_m, p.table_top_thickness_m
    leg, inset = 0.04, 0.04
    legs = [
        _box((cx + sx * (dx / 2 - inset), sy * (dy / 2 - inset), (zt - th) / 2), (leg, leg, zt - th))
        for sx in (-1, 1)
        for sy in (-1, 1)
    ]
    bx, by = p.box_xy_m
    hx, hy = p.room_half_size_m
    rx = 0.5  # room centre in x: the robot stands near one end, the table in the middle
    wall_t = 0.1
    objects = (
        SceneObject(name="floor", mesh=_box((rx, 0.0, -0.01), (2 * hx, 2 * hy, 0.02)), color_rgb=(150, 150, 150)),
        SceneObject(
            name="wall_front",
            mesh=_box((rx + hx + wall_t / 2, 0, p.wall_height_m / 2), (wall_t, 2 * hy, p.wall_height_m)),
            color_rgb=(225, 220, 205),
        ),
        SceneObject(
            name="wall_left",
            mesh=_box((rx, hy + wall_t / 2, p.wall_height_m / 2), (2 * hx, wall_t, p.wall_height_m)),
            color_rgb=(215, 215, 200),
        ),
        SceneObject(
            name="wall_right",
            mesh=_box((rx, -hy - wall_t / 2, p.wall_height_m / 2), (2 * hx, wall_t, p.wall_height_m)),
            color_rgb=(215, 215, 200),
        ),
        SceneObject(name="table_top", mesh=_box((cx, 0.0, zt - th / 2), (dx, dy, th)), color_rgb=(160, 110, 60)),
        SceneObject(name="table_legs", mesh=_merged(legs), color_rgb=(90, 60, 35)),
        SceneObject(name="mug", mesh=_mug(p), color_rgb=(30, 90, 200)),
        SceneObject(name="box", mesh=_box((bx, by, zt + p.box_size_m[2] / 2), p.box_size_m), color_rgb=(200, 60, 40)),
    )
    return DemoScene(params=p, objects=objects)
