"""Settings of the reference point-cloud policy `ved_pointnet` (registered with lerobot's config registry).

`lerobot-train --policy.type=ved_pointnet` finds this class once `ved_data.policy` is imported
(`--policy.discover_packages_path=ved_data.policy`). lerobot resolves the policy class and its
processors from this module's name by convention (`configuration_*` → `modeling_*` / `processor_*`,
`VedPointNetConfig` → `VedPointNetPolicy`, `make_ved_pointnet_pre_post_processors`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.utils.constants import OBS_STATE

POLICY_TYPE = "ved_pointnet"
# RISE / the paper: 20-step absolute action chunks.
PAPER_ACTION_CHUNK = 20


@PreTrainedConfig.register_subclass(POLICY_TYPE)
@dataclass
class VedPointNetConfig(PreTrainedConfig):
    """A PointNet-style (DP3-like) encoder over `point_cloud` + `point_cloud_label`, an MLP head to a 20-step chunk.

    Inputs: the packed cloud (xyz in metres, rgb, label one-hot; padding ignored) and, with
    `use_state`, `observation.state`. The state is the CER pose and width — the very embodiment
    cue the cue-conflict diagnostic probes — so it is off by default: the cloud already shows the CER.
    """

    chunk_size: int = PAPER_ACTION_CHUNK
    """Actions predicted per observation (the dataset is read with this many future actions)."""
    n_action_steps: int = PAPER_ACTION_CHUNK
    """Actions of a chunk executed by `select_action` before the next prediction."""
    point_hidden_dims: tuple[int, ...] = (64, 128, 256)
    """Widths of the shared per-point MLP; the last is the global feature's size (max-pooled)."""
    head_hidden_dim: int = 256
    """Width of the action head's hidden layers."""
    use_color: bool = True
    """Feed each point's rgb to the encoder (xyz and the label are always fed)."""
    use_state: bool = False
    """Also read `observation.state` (CER pose + width): a direct embodiment cue, off by default."""
    max_points: int | None = 4096
    """Valid points kept per cloud for the encoder (random subset in training, evenly spaced at inference); None keeps all."""
    xyz_center: tuple[float, float, float] = (0.0, -0.1, 0.8)
    """Subtracted from xyz before the encoder: the middle of the paper's workspace crop (camera frame, m)."""
    optimizer_lr: float = 1e-3
    optimizer_weight_decay: float = 1e-4

    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_action_steps > self.chunk_size:
            raise ValueError(f"n_action_steps ({self.n_action_steps}) cannot exceed chunk_size ({self.chunk_size})")
        if not self.point_hidden_dims:
            raise ValueError("point_hidden_dims needs at least one layer")
        if self.n_obs_steps != 1:
            raise ValueError(f"ved_pointnet reads one observation step, got n_obs_steps={self.n_obs_steps}")

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay)

    def get_scheduler_preset(self) -> None:
        return None

    def validate_features(self) -> None:
        """Keep as inputs only what the policy reads (the state, with `use_state`): the camera views and
        the other `observation.*` keys lerobot lists are dropped, so that neither the processors nor a
        caller (`ved-data diagnose`) decode or supply them. The cloud is read outside the features."""
        if self.action_feature is None:
            raise ValueError("ved_pointnet needs an 'action' output feature")
        if self.use_state and self.robot_state_feature is None:
            raise ValueError("use_state=True, but the dataset has no observation.state (export with --state cer)")
        self.input_features = {k: v for k, v in self.input_features.items() if self.use_state and k == OBS_STATE}

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None
