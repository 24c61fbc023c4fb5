"""The tabletop around the hand: a textured table, a back wall and a few simple objects.

Why: a hand over a flat grey void is neither what the pipeline will meet nor a fair test of the
embodiment mask; a table with texture, objects at their own depth, shadows and one object that
is really grasped and carried (so that it moves with the hand and hides part of it) is.

World frame: table top is the plane z = 0, +z up. Object frames sit at the object's centre
with +z along the object's vertical axis. Everything is triangles, so Open3D's
`RaycastingScene` intersects it exactly; `albedo` then colours each hit procedurally.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace

import numpy as np

logger = logging.getLogger(__name__)

MATERIAL_TABLE = 0
MATERIAL_WALL = 1
MATERIAL_FIRST_OBJECT = 2
"""Material id of object i is MATERIAL_FIRST_OBJECT + i (the grasped object is object 0)."""

TABLE_HALF_EXTENT = 2.0
WALL_DISTANCE = 0.9
"""Distance (m) of the back wall behind the workspace centre, along the camera's viewing azimuth."""
WALL_HEIGHT = 2.0
CYLINDER_SEGMENTS = 48
NOISE_TEXTURE_SIZE = 256
NOISE_TEXTURE_METRES = 0.5
"""The tileable noise texture spans this many metres of table."""
WOOD_BASE = np.array([0.42, 0.25, 0.13])
WOOD_DARK = np.array([0.26, 0.14, 0.07])
WALL_ALBEDO = np.array([0.62, 0.60, 0.55])
OBJECT_PALETTE = np.array(
    [
        [0.70, 0.08, 0.06],  # red
        [0.06, 0.22, 0.62],  # blue
        [0.10, 0.45, 0.12],  # green
        [0.75, 0.55, 0.05],  # yellow
        [0.35, 0.12, 0.45],  # purple
        [0.80, 0.80, 0.78],  # white
    ]
)
"""Linear-RGB albedos the objects are drawn from."""


@dataclass(frozen=True)
class SceneObject:
    """A box (size = x, y, z extents) or an upright cylinder (size = diameter, diameter, height)."""

    kind: str
    size: np.ndarray
    albedo: np.ndarray
    T_world_object: np.ndarray

    def __post_init__(self) -> None:
        if self.kind not in ("box", "cylinder"):
            raise ValueError(f"object kind must be 'box' or 'cylinder', got {self.kind!r}")
        if self.size.shape != (3,) or self.T_world_object.shape != (4, 4):
            raise ValueError("object size must be (3,) and T_world_object (4, 4)")

    @property
    def half_width(self) -> float:
        """Half the extent along the object's x axis: where pinching fingertips touch it."""
        return float(self.size[0] / 2.0)


@dataclass(frozen=True)
class TabletopScene:
    """Static description of a scene; the grasped object's pose per frame is given separately."""

    T_world_cam: np.ndarray
    objects: list[SceneObject]
    noise_texture: np.ndarray
    """(NOISE_TEXTURE_SIZE, NOISE_TEXTURE_SIZE) smooth noise in [0, 1] for wood and wall."""
    wood_angle: float = 0.0
    wall_normal_world: np.ndarray = field(default_factory=lambda: np.array([0.0, -1.0, 0.0]))
    wall_point_world: np.ndarray = field(default_factory=lambda: np.array([0.0, WALL_DISTANCE, 0.0]))
    wall_albedo: np.ndarray = field(default_factory=lambda: WALL_ALBEDO.copy())

    @property
    def T_cam_world(self) -> np.ndarray:
        return np.linalg.inv(self.T_world_cam)


def look_at(camera_position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_world_cam (4, 4) of an OpenCV camera (x right, y down, z forward) looking at target.

    World +z is up; the camera is never looking straight down in this module.
    """
    if camera_position.shape != (3,) or target.shape != (3,):
        raise ValueError("camera_position and target must be (3,)")
    z = target - camera_position
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = camera_position
    return T


def smooth_noise_texture(rng: np.random.Generator, size: int = NOISE_TEXTURE_SIZE) -> np.ndarray:
    """(size, size) tileable multi-octave value noise in [0, 1], made with FFT low-pass filters."""
    white = rng.standard_normal((size, size))
    spectrum = np.fft.fft2(white)
    f = np.sqrt(np.fft.fftfreq(size)[:, None] ** 2 + np.fft.fftfreq(size)[None, :] ** 2)
    octaves = sum(np.exp(-((f * size / (4.0 * 2**o)) ** 2)) * 0.6**o for o in range(4))
    noise = np.real(np.fft.ifft2(spectrum * octaves))
    noise = (noise - noise.min()) / (noise.max() - noise.min())
    return noise


def _sample_texture(texture: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a tileable texture at (N,) coordinates in metres."""
    n = texture.shape[0]
    x = (u / NOISE_TEXTURE_METRES) * n
    y = (v / NOISE_TEXTURE_METRES) * n
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = x - x0, y - y0
    x0, y0 = x0 % n, y0 % n
    x1, y1 = (x0 + 1) % n, (y0 + 1) % n
    top = texture[y0, x0] * (1 - fx) + texture[y0, x1] * fx
    bottom = texture[y1, x0] * (1 - fx) + texture[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def _box_mesh(size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8, 3) and outward-wound triangles (12, 3) of a centred box."""
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    vertices = signs * (size / 2.0)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return vertices, np.array(tris, dtype=np.int64)


def _cylinder_mesh(size: np.ndarray, segments: int = CYLINDER_SEGMENTS) -> tuple[np.ndarray, np.ndarray]:
    """Closed upright cylinder centred at the origin: vertices (2·segments + 2, 3), triangles."""
    angles = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    radius = size[0] / 2.0 / np.cos(np.pi / segments)  # circumscribe the true circle
    ring = np.stack([radius * np.cos(angles), radius * np.sin(angles)], axis=1)
    half = size[2] / 2.0
    bottom = np.column_stack([ring, np.full(segments, -half)])
    top = np.column_stack([ring, np.full(segments, half)])
    vertices = np.vstack([bottom, top, [[0, 0, -half], [0, 0, half]]])
    i = np.arange(segments)
    j = (i + 1) % segments
    side = np.concatenate([np.stack([i, j, j + segments], 1), np.stack([i, j + segments, i + segments], 1)])
    cb, ct = 2 * segments, 2 * segments + 1
    caps = np.concatenate([np.stack([np.full(segments, cb), j, i], 1),
                           np.stack([np.full(segments, ct), i + segments, j + segments], 1)])
    return vertices, np.concatenate([side, caps]).astype(np.int64)


def object_mesh(obj: SceneObject, T_world_object: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World-frame vertices (V, 3) and triangles (F, 3) of an object at a pose (default: its own)."""
    T = obj.T_world_object if T_world_object is None else T_world_object
    vertices, tris = _box_mesh(obj.size) if obj.kind == "box" else _cylinder_mesh(obj.size)
    return vertices @ T[:3, :3].T + T[:3, 3], tris


def background_meshes(scene: TabletopScene) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """World-frame (vertices, triangles, material) of the table plane and the back wall."""
    e = TABLE_HALF_EXTENT
    table = np.array([[-e, -e, 0.0], [e, -e, 0.0], [e, e, 0.0], [-e, e, 0.0]])
    n = scene.wall_normal_world
    side = np.cross(n, np.array([0.0, 0.0, 1.0]))
    p = scene.wall_point_world
    wall = np.array([p - e * side, p + e * side, p + e * side + [0, 0, WALL_HEIGHT],
                     p - e * side + [0, 0, WALL_HEIGHT]])
    quad = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    return [(table, quad, MATERIAL_TABLE), (wall, quad, MATERIAL_WALL)]


def albedo(scene: TabletopScene, material: np.ndarray, points_world: np.ndarray) -> np.ndarray:
    """(N, 3) linear-RGB albedo of scene hits from their (N,) material ids and (N, 3) positions."""
    if points_world.ndim != 2 or points_world.shape[1] != 3 or material.shape != points_world.shape[:1]:
        raise ValueError("albedo needs (N,) materials and (N, 3) world points")
    out = np.zeros_like(points_world)
    table = material == MATERIAL_TABLE
    if table.any():
        c, s = np.cos(scene.wood_angle), np.sin(scene.wood_angle)
        pts = points_world[table]
        u = c * pts[:, 0] + s * pts[:, 1]
        v = -s * pts[:, 0] + c * pts[:, 1]
        warp = _sample_texture(scene.noise_texture, u * 0.5, v * 2.0)
        grain = 0.5 + 0.5 * np.sin(2.0 * np.pi * (v * 40.0 + 3.0 * warp))
        fine = _sample_texture(scene.noise_texture, u * 0.8, v * 14.0)
        w = np.clip(0.7 * grain**3 + 0.3 * fine, 0.0, 1.0)[:, None]
        out[table] = WOOD_BASE * (1 - w) + WOOD_DARK * w
    wall = material == MATERIAL_WALL
    if wall.any():
        pts = points_world[wall]
        t = _sample_texture(scene.noise_texture, pts[:, 0] * 0.3 + pts[:, 1] * 0.3, pts[:, 2] * 0.3)
        out[wall] = scene.wall_albedo * (0.9 + 0.2 * t)[:, None]
    for i, obj in enumerate(scene.objects):
        sel = material == MATERIAL_FIRST_OBJECT + i
        if sel.any():
            # A lighter band around the object's middle, like a label, helps read its motion.
            pts = points_world[sel]
            out[sel] = obj.albedo
            T_obj_world = np.linalg.inv(obj.T_world_object)
            local_z = pts @ T_obj_world[2, :3] + T_obj_world[2, 3]
            band = np.abs(local_z) < obj.size[2] * 0.12
            if band.any():
                out[np.flatnonzero(sel)[band]] = 0.5 * obj.albedo + 0.45
    return out


def with_object_pose(scene: TabletopScene, index: int, T_world_object: np.ndarray) -> TabletopScene:
    """A copy of the scene with object `index` moved (used per frame for the grasped object)."""
    objects = list(scene.objects)
    o = objects[index]
    objects[index] = SceneObject(o.kind, o.size, o.albedo, T_world_object)
    return replace(scene, objects=objects)


def scene_triangles(scene: TabletopScene) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Per-geometry camera-frame vertices [(V_g, 3)], triangles [(F_g, 3)] and material ids (G,).

    Adding the geometries to an Open3D scene in this order makes geometry id g ↔ material g.
    """
    T = scene.T_cam_world
    parts = background_meshes(scene)
    parts += [(*object_mesh(o), MATERIAL_FIRST_OBJECT + i) for i, o in enumerate(scene.objects)]
    vertices, tris, materials = [], [], []
    for v, t, m in parts:
        vertices.append(v @ T[:3, :3].T + T[:3, 3])
        tris.append(t)
        materials.append(m)
    return vertices, tris, np.array(materials)
