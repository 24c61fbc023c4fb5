"""Sphere-trace the hand field, ray-cast the scene, shade both and composite them per pixel.

Why this way (measured, see shared/notes/synthetic-hand-bench.md): MediaPipe finds a smooth
SDF hand shaded with a wrapped Lambert far more reliably than primitive meshes. Open3D's
`RaycastingScene` gives each pixel's first hit on the hand primitives inflated by a margin,
so sphere tracing starts a few millimetres from the surface and needs only a handful of
steps; a reverse cast from behind gives where the inflated hand ends, so a ray that misses is
dropped as soon as it leaves it.

Depth is the ray's z (OpenCV camera frame). The embodiment mask is "hand hit nearer than the
scene hit" from the very same samples, so mask and depth agree exactly.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from ved_data.geometry.camera import CameraIntrinsics, ray_grid
from ved_data.synth import scene as scene_mod
from ved_data.synth.sdf_hand import MAX_SMOOTH_BULGE, CapsuleSet, HandSDF
from ved_data.synth.skeleton import MM

logger = logging.getLogger(__name__)

INFLATE = MAX_SMOOTH_BULGE + 2 * MM
"""Margin of the start-up mesh around the primitives: more than smooth blending can add."""
STEP_SCALE = 0.9
"""Sphere-tracing step as a fraction of the field value (the field is only a bound)."""
HIT_EPS = 0.1 * MM
MAX_STEPS = 64
LATE_HIT_EPS = 0.5 * MM
"""A ray still within this of the surface after MAX_STEPS counts as a (grazing) hit."""
SHADOW_OFFSET = 1.0 * MM
MESH_SEGMENTS = 16
MESH_RINGS = 8

SKIN_ALBEDO_SRGB = np.array([224.0, 172.0, 150.0]) / 255.0
SKIN_ALBEDO_NOISE = 0.01
WRAP_RGB = np.array([0.45, 0.25, 0.20])
"""Wrapped-Lambert wrap per colour channel: a cheap look of light scattered under skin."""


@dataclass(frozen=True)
class Lighting:
    """Key + fill directional lights and ambient, directions pointing *towards* the lights (world)."""

    key_dir_world: np.ndarray = field(default_factory=lambda: np.array([-0.45, -0.55, 1.0]))
    fill_dir_world: np.ndarray = field(default_factory=lambda: np.array([0.7, -0.4, 0.45]))
    key_intensity: float = 0.85
    fill_intensity: float = 0.30
    ambient: float = 0.22


@dataclass(frozen=True)
class Sleeve:
    """A fabric sleeve over the forearm from `start_m` along it (camera frame), Lambert-shaded."""

    wrist: np.ndarray
    forearm_dir: np.ndarray
    start_m: float
    albedo: np.ndarray


@dataclass(frozen=True)
class RenderStyle:
    """Optional departures from the plain look (the hard conditions of synth/conditions.py)."""

    exposure: float = 1.0
    """Linear gain before sRGB encoding; above 1 clips bright skin to near-white."""
    sleeve: Sleeve | None = None


@dataclass
class RenderedFrame:
    """One rendered view. color (H, W, 3) uint8 sRGB; depth_m (H, W) float32 (0 = no hit);
    mask (H, W) bool embodiment mask; hand_depth_m (H, W) float32 hand surface z (inf where the
    ray misses the hand, whether or not something hides it); scene_depth_m (H, W) float32 z of
    the scene behind the hand (0 = no hit); object_mask (H, W) bool pixels that show the grasped
    object (scene object 0) in front of everything else."""

    color: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    hand_depth_m: np.ndarray
    scene_depth_m: np.ndarray
    object_mask: np.ndarray


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1.0 / 2.4) - 0.055)


def _unit_sphere(rings: int = MESH_RINGS, segments: int = MESH_SEGMENTS) -> tuple[np.ndarray, np.ndarray]:
    """UV sphere circumscribing the unit sphere: vertices (V, 3), triangles (F, 3)."""
    scale = 1.0 / (np.cos(np.pi / segments) * np.cos(np.pi / (2 * rings)))
    theta = np.linspace(0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring_v = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], -1).reshape(-1, 3)
    vertices = np.vstack([[0, 0, 1], ring_v, [0, 0, -1]]) * scale
    tris = []
    j = np.arange(segments)
    jn = (j + 1) % segments
    tris.append(np.stack([np.zeros(segments, int), 1 + j, 1 + jn], 1))
    for r in range(rings - 2):
        a, b = 1 + r * segments, 1 + (r + 1) * segments
        tris.append(np.stack([a + j, b + j, b + jn], 1))
        tris.append(np.stack([a + j, b + jn, a + jn], 1))
    last = len(vertices) - 1
    base = 1 + (rings - 2) * segments
    tris.append(np.stack([base + j, np.full(segments, last), base + jn], 1))
    return vertices, np.concatenate(tris)


_SPHERE = _unit_sphere()


def capsule_mesh(capsules: CapsuleSet, inflate: float) -> tuple[np.ndarray, np.ndarray]:
    """One triangle mesh containing every (tapered) capsule grown by `inflate` metres.

    Returns vertices (V, 3) and triangles (F, 3): per capsule a side tube and two end spheres,
    all circumscribing the true surfaces so the mesh is a superset of them.
    """
    a, b = capsules.a, capsules.b
    s = len(a)
    axis = b - a
    length = np.linalg.norm(axis, axis=1, keepdims=True)
    w = axis / np.maximum(length, 1e-12)
    helper = np.where(np.abs(w[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    e1 = np.cross(w, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(w, e1)
    phi = np.linspace(0, 2 * np.pi, MESH_SEGMENTS, endpoint=False)
    ring = np.cos(phi)[None, :, None] * e1[:, None] + np.sin(phi)[None, :, None] * e2[:, None]
    scale = 1.0 / np.cos(np.pi / MESH_SEGMENTS)
    ra = (capsules.ra + inflate)[:, None, None] * scale
    rb = (capsules.rb + inflate)[:, None, None] * scale
    tube = np.concatenate([a[:, None] + ra * ring, b[:, None] + rb * ring], axis=1)  # (S, 2M, 3)
    j = np.arange(MESH_SEGMENTS)
    jn = (j + 1) % MESH_SEGMENTS
    tube_tris = np.concatenate([np.stack([j, jn, jn + MESH_SEGMENTS], 1), np.stack([j, jn + MESH_SEGMENTS, j + MESH_SEGMENTS], 1)])
    sv, st = _SPHERE
    spheres_a = a[:, None] + (capsules.ra + inflate)[:, None, None] * sv[None]
    spheres_b = b[:, None] + (capsules.rb + inflate)[:, None, None] * sv[None]
    per = [tube, spheres_a, spheres_b]
    per_tris = [tube_tris, st, st]
    vertices, tris, offset = [], [], 0
    for verts, t in zip(per, per_tris):
        n = verts.shape[1]
        vertices.append(verts.reshape(-1, 3))
        tris.append((t[None] + offset + n * np.arange(s)[:, None, None]).reshape(-1, 3))
        offset += n * s
    return np.concatenate(vertices), np.concatenate(tris)


def _raycast_scene(meshes: list[tuple[np.ndarray, np.ndarray]]) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    for vertices, tris in meshes:
        scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(tris.astype(np.uint32)))
    return scene


def _cast(scene: o3d.t.geometry.RaycastingScene, origins: np.ndarray, dirs: np.ndarray) -> dict[str, np.ndarray]:
    rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
    result = scene.cast_rays(o3d.core.Tensor(rays))
    return {k: result[k].numpy() for k in ("t_hit", "geometry_ids", "primitive_normals")}


def sphere_trace(sdf: Callable[[np.ndarray], np.ndarray], dirs_unit: np.ndarray, s_start: np.ndarray, s_end: np.ndarray) -> np.ndarray:
    """Distance (N,) along unit rays from the camera centre to the hand surface; inf for misses.

    sdf: any conservative distance field (N, 3) → (N,). dirs_unit: (N, 3). Marching runs
    from s_start and gives up beyond s_end (both (N,)).
    """
    if dirs_unit.ndim != 2 or dirs_unit.shape[1] != 3:
        raise ValueError(f"dirs_unit must be (N, 3), got {dirs_unit.shape}")
    s = s_start.astype(float).copy()
    hit = np.zeros(len(s), dtype=bool)
    active = np.flatnonzero(s < s_end)
    last_d = np.full(len(s), np.inf)
    for _ in range(MAX_STEPS):
        if active.size == 0:
            break
        d = sdf(dirs_unit[active] * s[active, None])
        last_d[active] = d
        converged = d < HIT_EPS
        hit[active[converged]] = True
        s[active] += np.where(converged, 0.0, np.maximum(d, 0.0) * STEP_SCALE)
        keep = ~converged & (s[active] < s_end[active])
        active = active[keep]
    late = active[np.abs(last_d[active]) < LATE_HIT_EPS]
    hit[late] = True
    return np.where(hit, s, np.inf)


def trace_hand(sdf: HandSDF, dirs: np.ndarray, s_limit: np.ndarray | None = None) -> np.ndarray:
    """Camera-frame z (N,) of the first hand-surface hit along rays (N, 3) from the origin.

    inf where the ray misses the hand or the hit would lie beyond `s_limit` (N,) (distance
    along the unit ray; used to skip hands hidden behind the scene).
    """
    if dirs.ndim != 2 or dirs.shape[1] != 3:
        raise ValueError(f"dirs must be (N, 3), got {dirs.shape}")
    norms = np.linalg.norm(dirs, axis=1)
    unit = dirs / norms[:, None]
    prims = sdf.primitives()
    mesh = capsule_mesh(prims, INFLATE)
    inflated = _raycast_scene([mesh])
    zeros = np.zeros_like(unit)
    s_in = _cast(inflated, zeros, unit)["t_hit"].astype(float)
    limit = np.full(len(unit), np.inf) if s_limit is None else s_limit
    candidates = np.flatnonzero(np.isfinite(s_in) & (s_in < limit))
    z = np.full(len(unit), np.inf)
    if candidates.size == 0:
        return z
    u = unit[candidates]
    # Far end of the inflated hand: cast back from beyond a bounding sphere.
    pts = np.concatenate([prims.a, prims.b])
    centre = pts.mean(axis=0)
    radius = np.max(np.linalg.norm(pts - centre, axis=1)) + max(prims.ra.max(), prims.rb.max()) + INFLATE
    b = u @ centre
    disc = np.maximum(b * b - (centre @ centre - radius * radius), 0.0)
    s_far = b + np.sqrt(disc) + 1e-3
    t_back = _cast(inflated, u * s_far[:, None], -u)["t_hit"].astype(float)
    s_exit = np.where(np.isfinite(t_back), s_far - t_back, s_far)
    s_end = np.minimum(s_exit + HIT_EPS, limit[candidates])
    s_hit = sphere_trace(sdf, u, s_in[candidates], s_end)
    z[candidates] = s_hit * u[:, 2]
    return z


def _wrapped_lambert(cos_angle: np.ndarray, wrap: np.ndarray) -> np.ndarray:
    """(N, 3) per-channel wrapped diffuse term for (N,) cosines."""
    return np.clip((cos_angle[:, None] + wrap[None]) / (1.0 + wrap[None]), 0.0, None)


def render_frame(
    camera: CameraIntrinsics,
    scene: scene_mod.TabletopScene,
    hand_sdf: HandSDF,
    lighting: Lighting,
    rng: np.random.Generator,
    style: RenderStyle | None = None,
) -> RenderedFrame:
    """Render one RGB-D frame of the hand in the scene (everything in the camera frame)."""
    style = style or RenderStyle()
    h, w = camera.height, camera.width
    ray_x, ray_y = ray_grid(camera)
    dirs = np.stack([ray_x.reshape(-1), ray_y.reshape(-1), np.ones(ray_x.size)], axis=-1)
    norms = np.linalg.norm(dirs, axis=1)
    unit = dirs / norms[:, None]
    zeros = np.zeros_like(unit)

    vertices, tris, materials = scene_mod.scene_triangles(scene)
    static = _raycast_scene(list(zip(vertices, tris)))
    hit = _cast(static, zeros, dirs)
    z_scene = hit["t_hit"].astype(float)  # z, because dirs have z = 1
    scene_found = np.isfinite(z_scene)
    z_hand = trace_hand(hand_sdf, dirs, np.where(scene_found, z_scene * norms, np.inf))
    mask = z_hand < z_scene
    depth = np.where(mask, z_hand, np.where(scene_found, z_scene, 0.0))

    R_cw = scene.T_cam_world[:3, :3]
    key = R_cw @ (lighting.key_dir_world / np.linalg.norm(lighting.key_dir_world))
    fill = R_cw @ (lighting.fill_dir_world / np.linalg.norm(lighting.fill_dir_world))
    linear = np.zeros((h * w, 3))

    # Scene surfaces: Lambert, key light shadowed by objects and the hand's primitives.
    sel = np.flatnonzero(~mask & scene_found)
    points = dirs[sel] * z_scene[sel, None]
    normals = hit["primitive_normals"][sel].astype(float)
    normals *= np.where(np.einsum("ij,ij->i", normals, unit[sel]) > 0, -1.0, 1.0)[:, None]
    occluders = list(zip(vertices, tris)) + [capsule_mesh(hand_sdf.primitives(), 0.0)]
    shadow_scene = _raycast_scene(occluders)
    origins = points + normals * SHADOW_OFFSET
    lit = ~np.isfinite(_cast(shadow_scene, origins, np.broadcast_to(key, origins.shape))["t_hit"])
    material = materials[hit["geometry_ids"][sel].astype(np.int64)]
    T_world_cam = scene.T_world_cam
    points_world = points @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
    alb = scene_mod.albedo(scene, material, points_world)
    diffuse = (
        lighting.ambient
        + lighting.key_intensity * np.clip(normals @ key, 0, None) * lit
        + lighting.fill_intensity * np.clip(normals @ fill, 0, None)
    )
    linear[sel] = alb * diffuse[:, None]

    # Hand: wrapped Lambert on the SDF normal; objects (not the hand) may shadow it.
    hsel = np.flatnonzero(mask)
    if hsel.size:
        hpoints = dirs[hsel] * z_hand[hsel, None]
        hnormals = hand_sdf.normals(hpoints)
        horigins = hpoints + hnormals * (SHADOW_OFFSET * 3)
        hlit = ~np.isfinite(_cast(static, horigins, np.broadcast_to(key, horigins.shape))["t_hit"])
        skin = srgb_to_linear(SKIN_ALBEDO_SRGB)[None] * (1.0 + SKIN_ALBEDO_NOISE * rng.standard_normal((hsel.size, 1)))
        shade = (
            lighting.ambient
            + lighting.key_intensity * _wrapped_lambert(hnormals @ key, WRAP_RGB) * hlit[:, None]
            + lighting.fill_intensity * _wrapped_lambert(hnormals @ fill, WRAP_RGB)
        )
        linear[hsel] = skin * shade
        if style.sleeve is not None:
            sl = style.sleeve
            covered = (hpoints - sl.wrist) @ sl.forearm_dir >= sl.start_m
            fabric = (
                lighting.ambient
                + lighting.key_intensity * np.clip(hnormals[covered] @ key, 0, None) * hlit[covered]
                + lighting.fill_intensity * np.clip(hnormals[covered] @ fill, 0, None)
            )
            linear[hsel[covered]] = sl.albedo[None] * fabric[:, None]

    if style.exposure != 1.0:
        linear *= style.exposure
    object_mask = np.zeros(h * w, dtype=bool)
    object_mask[sel] = material == scene_mod.MATERIAL_FIRST_OBJECT
    color = np.round(linear_to_srgb(linear) * 255.0).astype(np.uint8).reshape(h, w, 3)
    return RenderedFrame(
        color=color,
        depth_m=depth.reshape(h, w).astype(np.float32),
        mask=mask.reshape(h, w),
        hand_depth_m=z_hand.reshape(h, w).astype(np.float32),
        scene_depth_m=np.where(scene_found, z_scene, 0.0).reshape(h, w).astype(np.float32),
        object_mask=object_mask.reshape(h, w),
    )
