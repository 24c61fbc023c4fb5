"""Settings of configuration-decorrelation augmentation, and the dataset geometry it needs.

Why two objects: `AugmentConfig` is the method's knobs (the paper's defaults as named fields,
appendix "Perturbation and Recovery Generation"); `DatasetGeometry` is what the dataset itself
fixes (CER design, gripper sizes, voxel size, workspace crop, intrinsics), read once from the
provenance file `meta/ved_data.json` that the export stage writes, so that an augmented CER is
built exactly like the exported ones.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from ved_data.cer import CER_DESIGNS, GripperGeometry
from ved_data.errors import VedError
from ved_data.geometry.camera import CameraIntrinsics
from ved_data.geometry.voxel import WorkspaceBox

logger = logging.getLogger(__name__)

PROVENANCE_FILE = "meta/ved_data.json"
# Paper defaults (appendix "Configuration-Decorrelation Augmentation").
PAPER_AUGMENT_PROBABILITY = 0.5
PAPER_MAX_ROTATION_DEG = 60.0
PAPER_V_MAX_M_PER_STEP = 0.02
PAPER_OMEGA_MAX_RAD_PER_STEP = 0.15
PAPER_ACTION_CHUNK = 20
# Our choices where the paper only says "within the workspace" / "collision constraints".
DEFAULT_MAX_TRANSLATION_M = 0.10
DEFAULT_COLLISION_DISTANCE_M = 0.01
DEFAULT_MAX_TRIES = 10


class AugmentError(VedError, ValueError):
    """The dataset cannot be augmented (missing provenance, features or settings)."""


class AugmentConfig(BaseModel):
    """Configuration-decorrelation augmentation settings (paper defaults).

    The perturbation ΔT is a rotation about the *gripper origin* (axis uniform on the sphere,
    angle uniform in [0, max_rotation_deg]) followed by a translation in the *camera frame*
    (uniform in a ball of radius `max_translation_m`): T̃ = (R_Δ R, p + Δp). Written as a left
    product T̃ = ΔT · T, ΔT = Trans(p + Δp) · Rot(R_Δ) · Trans(−p).
    """

    model_config = ConfigDict(extra="forbid", frozen=True, use_attribute_docstrings=True)

    p: float = Field(default=PAPER_AUGMENT_PROBABILITY, ge=0, le=1)
    """Probability of perturbing a recovery-eligible sample (paper p_aug = 0.5)."""
    max_rotation_deg: float = Field(default=PAPER_MAX_ROTATION_DEG, ge=0, le=180)
    """Largest perturbation angle, degrees (paper: within 60°)."""
    max_translation_m: float = Field(default=DEFAULT_MAX_TRANSLATION_M, ge=0)
    """Radius of the ball the position offset is drawn from, metres."""
    v_max: float = Field(default=PAPER_V_MAX_M_PER_STEP, gt=0)
    """Recovery speed cap, metres per step (paper 0.02)."""
    omega_max: float = Field(default=PAPER_OMEGA_MAX_RAD_PER_STEP, gt=0)
    """Recovery angular speed cap, radians per step (paper 0.15)."""
    collision_distance_m: float = Field(default=DEFAULT_COLLISION_DISTANCE_M, ge=0)
    """A CER point nearer than this to a scene point is a collision (0 disables the check)."""
    check_recovery_collisions: bool = True
    """Also reject perturbations whose recovery poses (not only T̃) put the CER in collision."""
    ignore_points_near_demo_cer: bool = True
    """Scene points within the collision distance of the demonstrated CER are hand leftovers, not obstacles."""
    require_cer_in_workspace: bool = True
    """Reject T̃ when a CER point falls outside the workspace crop (a real capture would crop it)."""
    max_tries: int = Field(default=DEFAULT_MAX_TRIES, ge=1)
    """Perturbations tried before giving up and returning the original sample."""
    chunk_size: int = Field(default=PAPER_ACTION_CHUNK, ge=1)
    """Action chunk length the dataset is loaded with (paper/RISE: 20)."""


@dataclass(frozen=True)
class DatasetGeometry:
    """What a ved-data dataset fixes about its CER and clouds (from `meta/ved_data.json`)."""

    design: str
    gripper: GripperGeometry
    voxel_size: float
    workspace: WorkspaceBox
    intrinsics: CameraIntrinsics | None
    camera_key: str
    num_points: int


def load_provenance(dataset_root: Path | str) -> dict:
    """The dataset's `meta/ved_data.json` as a dict (raises `AugmentError` when missing)."""
    path = Path(dataset_root) / PROVENANCE_FILE
    if not path.is_file():
        raise AugmentError(f"{path}: missing; only datasets exported by ved-data carry the CER geometry")
    return json.loads(path.read_text())


def dataset_geometry(provenance: dict) -> DatasetGeometry:
    """Build `DatasetGeometry` from a provenance dict, naming every missing key at once."""
    recipe = provenance.get("recipe", {})
    problems = [key for key in ("cer_design", "voxel_size", "workspace_crop") if key not in provenance]
    if "gripper" not in recipe:
        problems.append("recipe.gripper")
    if problems:
        raise AugmentError(f"meta/ved_data.json lacks {', '.join(problems)}")
    design = provenance["cer_design"]
    if design not in CER_DESIGNS:
        raise AugmentError(f"meta/ved_data.json: unknown CER design {design!r}")
    g = recipe["gripper"]
    gripper = GripperGeometry(finger_size=tuple(g["finger_size"]), bar_thickness=g["bar_thickness"], max_width=g["max_width"])
    crop = provenance["workspace_crop"]
    camera = provenance.get("camera")
    intrinsics = None
    if camera:
        fields = {k: camera[k] for k in ("width", "height", "fx", "fy", "cx", "cy")}
        distortion = camera.get("distortion")
        intrinsics = CameraIntrinsics(**fields, distortion=tuple(distortion) if distortion else None)
    export = recipe.get("export", {})
    num_points = provenance.get("counts", {}).get("num_points", export.get("num_points"))
    return DatasetGeometry(
        design=design,
        gripper=gripper,
        voxel_size=float(provenance["voxel_size"]),
        workspace=WorkspaceBox(tuple(crop["min"]), tuple(crop["max"])),
        intrinsics=intrinsics,
        camera_key=export.get("camera_key", "cam"),
        num_points=int(num_points) if num_points is not None else -1,
    )


def load_dataset_geometry(dataset_root: Path | str) -> DatasetGeometry:
    """`DatasetGeometry` of the ved-data dataset at `dataset_root`."""
    return dataset_geometry(load_provenance(dataset_root))


def chunk_delta_timestamps(fps: float, chunk_size: int = PAPER_ACTION_CHUNK) -> dict[str, list[float]]:
    """LeRobot `delta_timestamps` for an action chunk of `chunk_size` steps at `fps`."""
    return {"action": [i / fps for i in range(chunk_size)]}


def as_float64(array) -> np.ndarray:
    """A torch tensor or array as a float64 numpy array (no copy for float64 numpy input)."""
    if hasattr(array, "detach"):
        array = array.detach().cpu().numpy()
    return np.asarray(array, dtype=np.float64)
