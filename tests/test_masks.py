"""Embodiment masks on real SR305 depth frames and on a synthetic hand-touching-a-box scene.

The real frames are depth only, and the repository's annotations.txt labels whole sequences
(gesture, which hand), not pixels; so the landmark pixels below were placed by hand on the
depth images (wrist, MCPs, fingertips), and each frame's hand box by eye. The checks: the mask
covers the hand, follows the forearm, and leaves the body behind it out.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import TEST_DATA
from ved_data.errors import VedError
from ved_data.perception.lifting import backproject, project, sample_landmark_depth
from ved_data.perception.masks import (
    MASK_DILATION_PX,
    MaskConfig,
    decode_masks,
    embodiment_mask,
    encode_masks,
)

SR305 = TEST_DATA / "sr305_hand_depth"
SR305_K = (476.007, 476.007, 313.683, 242.755)          # readme.txt: f, principal point
SR305_UNITS_PER_M = 8000.0                                 # 0.125 mm per unit

# frame -> (hand-placed landmark pixels {index: (x, y)}, hand box (x0, y0, x1, y1),
#           forearm box reaching the image border (x0, y0, x1, y1) or None)
SR305_FRAMES = {
    "20210326-231615/0": (
        {0: (272, 338), 4: (306, 296), 5: (283, 268), 8: (292, 226), 9: (264, 266), 12: (256, 216),
         13: (250, 272), 16: (238, 226), 17: (240, 282), 20: (221, 255)},
        (215, 210, 322, 340), (235, 380, 300, 480)),
    "20210326-230536/30": (
        {0: (323, 317), 4: (252, 265), 5: (262, 328), 8: (208, 330), 9: (267, 338), 12: (207, 365),
         13: (273, 347), 16: (222, 378), 17: (282, 355), 20: (252, 388)},
        (205, 262, 335, 392), None),           # arm runs into the body: no border exit
    "20210326-230536/150": (
        {0: (293, 183), 4: (222, 268), 5: (287, 257), 8: (288, 332), 9: (310, 257), 12: (340, 333),
         13: (330, 250), 16: (363, 315), 17: (347, 240), 20: (377, 280)},
        (218, 175, 382, 337), (190, 0, 330, 120)),
}


def load_sr305(name: str) -> np.ndarray:
    raw = cv2.imread(str(SR305 / f"{name}.png"), cv2.IMREAD_UNCHANGED)
    assert raw is not None and raw.dtype == np.uint16 and raw.shape == (480, 640)
    return raw.astype(np.float32) / SR305_UNITS_PER_M


def hand_placed_landmarks(depth: np.ndarray, placed: dict[int, tuple[int, int]]):
    """(21, 2) pixels and (21, 3) camera points for the placed landmarks (others NaN)."""
    pixels = np.full((21, 2), np.nan)
    for index, xy in placed.items():
        pixels[index] = xy
    z, _ = sample_landmark_depth(depth, pixels)
    points = np.full((21, 3), np.nan)
    ok = np.isfinite(z)
    points[ok] = backproject(pixels[ok], z[ok], SR305_K)
    return pixels, points


@pytest.mark.parametrize("name", sorted(SR305_FRAMES))
def test_real_sr305_mask_covers_hand_and_forearm_not_body(name, tmp_path):
    placed, (x0, y0, x1, y1), forearm_box = SR305_FRAMES[name]
    depth = load_sr305(name)
    pixels, points = hand_placed_landmarks(depth, placed)
    assert np.isfinite(points[list(placed)]).all(), "every placed landmark should sit on valid depth"
    mask, info = embodiment_mask(depth, pixels, points, SR305_K)
    assert info.method == "depth_region" and info.num_seeds == len(placed)

    hand_z = np.nanmedian(points[:, 2])
    box = np.zeros_like(mask)
    box[y0:y1, x0:x1] = True
    hand_pixels = box & (depth > 0) & (np.abs(depth - hand_z) < 0.06)
    body_pixels = (depth > 0) & (depth > hand_z + 0.12)
    assert hand_pixels.sum() > 3000
    assert mask[hand_pixels].mean() > 0.97
    # In frame 30 the forearm's far end lies > 12 cm behind the hand where it enters the body, so
    # "body" by depth holds a few forearm pixels; the traced forearm reaches them (4.6 %).
    assert mask[body_pixels].mean() < 0.06
    if forearm_box is not None:      # the forearm is followed to the image border
        fx0, fy0, fx1, fy1 = forearm_box
        forearm = np.zeros_like(mask)
        forearm[fy0:fy1, fx0:fx1] = True
        forearm &= (depth > 0) & (depth < hand_z + 0.09)
        assert forearm.sum() > 1500
        assert mask[forearm].mean() > 0.97
        border_rows = mask[-3:] if fy1 == mask.shape[0] else mask[:3]
        assert border_rows[:, fx0:fx1].any()

    picture = cv2.applyColorMap((np.clip((depth - 0.45) / 0.55, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_JET)
    picture[depth == 0] = 0
    picture[mask] = (0.4 * picture[mask] + 153).astype(np.uint8)
    assert cv2.imwrite(str(tmp_path / f"{name.replace('/', '_')}_mask.png"), picture)


def test_an_arm_trace_that_does_not_stop_at_a_wide_surface_would_swallow_the_body():
    """Frame 30: the arm runs, depth-continuous, straight back into the body; the trace stops at
    the slab that fills its whole tube (the body), a trace told never to stop does not."""
    placed = SR305_FRAMES["20210326-230536/30"][0]
    depth = load_sr305("20210326-230536/30")
    pixels, points = hand_placed_landmarks(depth, placed)
    hand_z = np.nanmedian(points[:, 2])
    body = (depth > hand_z + 0.12)
    bounded, _ = embodiment_mask(depth, pixels, points, SR305_K)
    unbounded, _ = embodiment_mask(depth, pixels, points, SR305_K,
                                   MaskConfig(arm_max_fill=1.0, arm_radius_m=0.3))
    assert bounded[body].mean() < 0.06            # the forearm's far end only (see above)
    assert unbounded[body].mean() > 0.2


# ----------------------------------------------------------------------------- synthetic scene

K = (600.0, 600.0, 320.0, 240.0)
H, W = 480, 640
TABLE_Y = 0.08                                       # table plane y = 0.08 m (camera y points down)
BOX_MIN, BOX_MAX = np.array([-0.08, -0.02, 0.62]), np.array([0.04, TABLE_Y, 0.72])
FAR_WALL_Z = 1.5
BONES = [(0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (0, 9), (9, 10), (10, 11),
         (11, 12), (0, 13), (13, 14), (14, 15), (15, 16), (0, 17), (17, 18), (18, 19), (19, 20),
         (5, 9), (9, 13), (13, 17)]
RADIUS = np.array([0.022, 0.015, 0.012, 0.010, 0.008] + [0.011, 0.009, 0.008, 0.008] * 4)


def pressing_hand() -> np.ndarray:
    """(21, 3) joints of a flat right hand, palm to the camera, fingers pointing -x, whose
    fingertips press on the box's front face (z = 0.62) from in front."""
    wrist = np.array([0.17, 0.02, 0.60])
    joints = np.zeros((21, 3))
    joints[0] = wrist
    finger_rows = {5: (-0.022, 0.085), 9: (0.0, 0.095), 13: (0.019, 0.090), 17: (0.036, 0.075)}
    for mcp, (dy, length) in finger_rows.items():           # MCP, PIP, DIP, tip along -x
        joints[mcp:mcp + 4] = wrist + np.array([[-0.075 - length * f, dy, 0.0] for f in (0, 0.45, 0.75, 1.0)])
    joints[1:5] = wrist + np.array([[-0.03, -0.03, 0], [-0.055, -0.045, 0], [-0.08, -0.05, 0], [-0.10, -0.05, 0]])
    tip_z = BOX_MIN[2] - RADIUS[8]
    for tip in (4, 8, 12, 16, 20):                          # distal segments dip onto the box face
        joints[tip, 2] = tip_z
        joints[tip - 1, 2] = 0.5 * (tip_z + wrist[2])
    return joints


def render_scene(joints: np.ndarray):
    """Depth (H, W) and labels (H, W): 0 wall, 1 table, 2 box, 3 hand (+ forearm)."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - K[2]) / K[0], (v - K[3]) / K[1], np.ones_like(u)], -1).reshape(-1, 3)
    t_best = np.full(rays.shape[0], FAR_WALL_Z)              # rays have d_z = 1, so t = z
    label = np.zeros(rays.shape[0], dtype=np.int8)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_table = np.where(rays[:, 1] > 0, TABLE_Y / rays[:, 1], np.inf)
        closer = t_table < t_best
        t_best[closer], label[closer] = t_table[closer], 1
        t0, t1 = BOX_MIN / rays, BOX_MAX / rays
        t_near = np.minimum(t0, t1).max(axis=1)
        t_far = np.maximum(t0, t1).min(axis=1)
    hit_box = (t_near <= t_far) & (t_near > 0) & (t_near < t_best)
    t_best[hit_box], label[hit_box] = t_near[hit_box], 2
    s = np.linspace(0, 1, 14)[:, None]
    centres = np.concatenate([joints[a] * (1 - s) + joints[b] * s for a, b in BONES] +
                             [joints[0] + np.linspace(0.0, 0.4, 60)[:, None] * [1.0, 0.0, 0.02]])
    radii = np.concatenate([RADIUS[a] * (1 - s[:, 0]) + RADIUS[b] * s[:, 0] for a, b in BONES] +
                           [np.linspace(0.026, 0.034, 60)])
    unit = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    for chunk in range(0, rays.shape[0], 20000):
        d = unit[chunk:chunk + 20000]
        b = d @ centres.T
        disc = b ** 2 - np.sum(centres ** 2, axis=1)[None] + radii[None] ** 2
        t = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), np.inf).min(axis=1)
        z = t * d[:, 2]
        closer = z < t_best[chunk:chunk + 20000]
        idx = np.flatnonzero(closer) + chunk
        t_best[idx], label[idx] = z[closer], 3
    return t_best.reshape(H, W).astype(np.float32), label.reshape(H, W)


@pytest.fixture(scope="module")
def box_scene():
    joints = pressing_hand()
    depth, label = render_scene(joints)
    rng = np.random.default_rng(0)
    depth = depth + rng.normal(0, 0.001, depth.shape).astype(np.float32)
    return joints, depth, label


def test_hand_touching_a_box_on_a_table_does_not_swallow_the_box(box_scene, tmp_path):
    joints, depth, label = box_scene
    pixels = project(joints, K)
    hand, box, table = label == 3, label == 2, label == 1
    assert box.sum() > 3000 and hand.sum() > 8000
    mask, info = embodiment_mask(depth, pixels, joints, K)
    assert info.method == "depth_region"
    assert mask[hand].mean() > 0.97
    assert mask[:, -5:][hand[:, -5:]].mean() > 0.9                 # forearm reaches the border
    # Only the contact zone goes: box pixels over 4 cm (~39 px) from the hand stay, and the table
    # likewise: only a fringe of it near the hand.
    distance_to_hand = cv2.distanceTransform((~hand).astype(np.uint8), cv2.DIST_L2, 5)
    assert mask[box].mean() < 0.35
    assert not mask[box & (distance_to_hand > 39)].any()
    assert not mask[table & (distance_to_hand > 39)].any()
    assert mask[table].mean() < 0.035       # the traced forearm's tube takes a fringe of table beside it

    unbounded, _ = embodiment_mask(depth, pixels, joints, K,
                                   MaskConfig(finger_bound_m=1.0, palm_bound_m=1.0))
    assert unbounded[box].mean() > 0.9                               # the bound is what saves it
    picture = np.zeros((H, W, 3), np.uint8)
    picture[..., 0], picture[..., 1] = label * 60, mask * 255
    assert cv2.imwrite(str(tmp_path / "box_scene_mask.png"), picture)


def test_dilation_grows_the_region_by_the_kernel(box_scene):
    joints, depth, _ = box_scene
    pixels = project(joints, K)
    tight, tight_info = embodiment_mask(depth, pixels, joints, K, MaskConfig(dilation_px=0))
    wide, wide_info = embodiment_mask(depth, pixels, joints, K)
    assert MASK_DILATION_PX == 10 and MaskConfig().dilation_px == MASK_DILATION_PX
    assert tight_info.region_px == wide_info.region_px == tight.sum()
    assert (wide | tight).sum() == wide.sum() and wide.sum() > tight.sum()
    grown = cv2.dilate(tight.astype(np.uint8), np.ones((10, 10), np.uint8)).astype(bool)
    assert np.array_equal(wide, grown)


def test_missing_3d_landmarks_fall_back_to_the_landmark_hull(box_scene):
    joints, depth, _ = box_scene
    pixels = project(joints, K)
    mask, info = embodiment_mask(depth, pixels, np.full((21, 3), np.nan), K)
    assert info.method == "landmark_hull" and mask.any()
    hull = cv2.convexHull(np.round(pixels).astype(np.int32))
    inside_x, inside_y = np.round(pixels.mean(axis=0)).astype(int)
    assert cv2.pointPolygonTest(hull, (int(inside_x), int(inside_y)), False) >= 0 and mask[inside_y, inside_x]
    empty, info = embodiment_mask(depth, np.full((21, 2), np.nan), np.full((21, 3), np.nan), K)
    assert info.method == "empty" and not empty.any()


def test_bad_inputs_raise():
    depth = np.zeros((10, 10), np.float32)
    with pytest.raises(VedError, match="21, 2"):
        embodiment_mask(depth, np.zeros((5, 2)), np.zeros((21, 3)), K)
    with pytest.raises(VedError, match="float"):
        embodiment_mask(depth.astype(np.uint16), np.zeros((21, 2)), np.zeros((21, 3)), K)


def test_encode_decode_round_trip_and_size():
    rng = np.random.default_rng(1)
    masks = np.zeros((7, 480, 640), dtype=bool)
    for t in range(7):
        cv2.circle(masks[t].view(np.uint8), (int(rng.integers(100, 540)), 240), 60, 1, -1)
    masks[3, 5:9, 600:611] = True
    masks[6, -1, -1] = True                               # last bit of a non-multiple-of-8 stream
    data = encode_masks(masks)
    assert np.array_equal(decode_masks(data), masks)
    assert len(data) < masks.size / 8 / 20                 # far smaller than even packed bits
    odd = rng.random((2, 3, 5)) > 0.5
    assert np.array_equal(decode_masks(encode_masks(odd)), odd)
    with pytest.raises(VedError):
        decode_masks(b"nope" + data[4:])
    with pytest.raises(VedError):
        encode_masks(masks.astype(np.uint8))


# ----------------------------------------------------------------------------- backends


def test_precomputed_mask_backend_round_trips_pngs(box_scene, tmp_path):
    from ved_data.perception.backends import get_mask_backend, write_mask_pngs

    joints, depth, _ = box_scene
    pixels = project(joints, K)
    depth_backend = get_mask_backend("depth_region")
    made, info = depth_backend.mask(0, depth, pixels, joints, K)
    assert depth_backend.name == "depth_region" and info.method == "depth_region"
    masks = np.stack([made, ~made, np.zeros_like(made)])
    paths = write_mask_pngs(masks, tmp_path / "masks", frame_indices=[5, 6, 7])
    assert [p.name for p in paths] == ["000005.png", "000006.png", "000007.png"]
    backend = get_mask_backend("precomputed", folder=tmp_path / "masks")
    for index, expected in zip([5, 6, 7], masks):
        loaded, loaded_info = backend.mask(index, depth, pixels, joints, K)
        assert np.array_equal(loaded, expected) and loaded_info.method == "precomputed"
    grown, _ = get_mask_backend("precomputed", folder=tmp_path / "masks", dilation_px=10).mask(5, depth)
    assert grown.sum() > made.sum()
    with pytest.raises(VedError, match="frame 8"):
        backend.mask(8, depth)


def test_mask_registry_errors_are_clear(tmp_path):
    from ved_data.errors import BackendUnavailableError
    from ved_data.perception.backends import get_mask_backend

    with pytest.raises(VedError, match="unknown mask backend 'segformer'; available: depth_region, precomputed, sam2"):
        get_mask_backend("segformer")
    with pytest.raises(BackendUnavailableError, match="sam2"):           # not installed here
        get_mask_backend("sam2", checkpoint=tmp_path / "sam2.pt", model_cfg="configs/sam2.1/sam2.1_hiera_s.yaml")
    with pytest.raises(VedError, match="not found"):
        get_mask_backend("precomputed", folder=tmp_path / "missing")
    with pytest.raises(VedError, match="bad options"):
        get_mask_backend("depth_region", dilation=3)


@pytest.mark.parametrize("shape", [(5, 7, 9), (3, 48, 64), (1, 5, 5)])
def test_the_packed_store_writes_the_same_stream_as_the_stacked_encoder(shape, tmp_path):
    """The masks stage packs frames into an on-disk store as it makes them (memory bounded by a
    frame, not the episode); its stream must equal encode_masks of the stacked frames, also when a
    frame's pixel count is not a multiple of 8."""
    from ved_data.perception.mask_codec import PackedMaskStore

    masks = np.random.default_rng(0).random(shape) > 0.7
    store = PackedMaskStore(tmp_path / "scratch.bits", *shape)
    for t, mask in enumerate(masks):
        store[t] = mask
    assert (store[shape[0] - 1] == masks[-1]).all() and store.area(0) == int(masks[0].sum())
    maps = Path("/proc/self/maps")
    if maps.is_file():  # not memory-mapped: mapped pages would count in the process's RSS
        assert str(tmp_path / "scratch.bits") not in maps.read_text()
    with pytest.raises(IndexError):
        store[shape[0]]
    store.write(tmp_path / "masks.bin")
    store.close()
    assert (tmp_path / "masks.bin").read_bytes() == encode_masks(masks)
    assert not (tmp_path / "scratch.bits").exists()
