"""The reference point-cloud policy: a shared per-point MLP, a masked max-pool, an MLP to the action chunk.

Why this shape: it is the encoder family the 3-D policy literature starts from (PointNet; DP3's
"compact" encoder is the same shared MLP + LayerNorm + max-pool), it needs no compiled extension,
and it trains on a laptop CPU in minutes and on a GPU unchanged. It is the backbone of our own
checks (training through `lerobot-train`, the cue-conflict diagnostic, `ved-data bench efr`),
not a claim to match RISE's sparse-convolution transformer.

Each valid point (label 1 scene, 2 CER; 0 is padding and never read) enters as
[xyz − centre, rgb (optional), one-hot(scene, CER)]. Training keeps a random subset of
`max_points` valid points per cloud, always every CER point; inference keeps an evenly spread,
deterministic subset. Outputs and loss are in lerobot's normalized action space (L1, padded
steps excluded), as ACT does; the postprocessor un-normalizes.
"""

from __future__ import annotations

from collections import deque

import torch
from torch import Tensor, nn

from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE

from ved_data.export.lerobot_features import LABEL_CER, LABEL_SCENE, POINT_CHANNELS
from ved_data.policy.configuration_ved_pointnet import VedPointNetConfig

CLOUD_KEY = "point_cloud"
LABEL_KEY = "point_cloud_label"
ACTION_DIM = 10
_GOLDEN = 0.6180339887498949  # low-discrepancy spacing of the deterministic inference subset


def select_points(labels: Tensor, max_points: int | None, training: bool) -> Tensor:
    """(B, M) indices of the points the encoder reads: every CER point first, then scene points.

    Random among scene points in training (a fresh subset every step), evenly spread otherwise.
    Padding is chosen only when a cloud has fewer than M valid points (its mask drops it later).
    """
    batch, n = labels.shape
    m = n if max_points is None else min(int(max_points), n)
    if training:
        spread = torch.rand(batch, n, device=labels.device)
    else:
        spread = (torch.arange(n, device=labels.device, dtype=torch.float64) * _GOLDEN % 1.0).float().expand(batch, n)
    score = spread + (labels == LABEL_SCENE).float() + 2.0 * (labels == LABEL_CER).float()
    return torch.topk(score, m, dim=1, sorted=False).indices


class PointEncoder(nn.Module):
    """Per-point MLP (Linear + LayerNorm + ReLU) and a max-pool over the valid points: (B, M, C) → (B, D)."""

    def __init__(self, in_channels: int, hidden_dims: tuple[int, ...]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = in_channels
        for out in hidden_dims:
            layers += [nn.Linear(width, out), nn.LayerNorm(out), nn.ReLU()]
            width = out
        self.mlp = nn.Sequential(*layers)
        self.out_dim = width

    def forward(self, features: Tensor, valid: Tensor) -> Tensor:
        per_point = self.mlp(features)
        per_point = per_point.masked_fill(~valid[..., None], float("-inf"))
        pooled = per_point.max(dim=1).values
        return torch.nan_to_num(pooled, neginf=0.0)  # a cloud with no valid point pools to zeros


class VedPointNetPolicy(PreTrainedPolicy):
    """lerobot policy reading ved-data's `point_cloud` / `point_cloud_label` (see the module docstring)."""

    config_class = VedPointNetConfig
    name = "ved_pointnet"

    def __init__(self, config: VedPointNetConfig, **kwargs) -> None:
        super().__init__(config)
        config.validate_features()
        self.config = config
        in_channels = 3 + (3 if config.use_color else 0) + 2
        self.encoder = PointEncoder(in_channels, tuple(config.point_hidden_dims))
        state_dim = config.robot_state_feature.shape[0] if config.use_state else 0
        head_in = self.encoder.out_dim + state_dim
        hidden = config.head_hidden_dim
        self.head = nn.Sequential(
            nn.Linear(head_in, hidden), nn.LayerNorm(hidden), nn.ReLU(),
            nn.Linear(hidden, hidden), nn.ReLU(),
            nn.Linear(hidden, config.chunk_size * ACTION_DIM),
        )
        self.register_buffer("xyz_center", torch.tensor(config.xyz_center, dtype=torch.float32), persistent=False)
        self.reset()

    def get_optim_params(self) -> dict:
        return self.parameters()

    def reset(self) -> None:
        self._queue: deque[Tensor] = deque(maxlen=self.config.n_action_steps)

    def _features(self, batch: dict[str, Tensor]) -> Tensor:
        if CLOUD_KEY not in batch or LABEL_KEY not in batch:
            raise KeyError(
                f"ved_pointnet needs {CLOUD_KEY!r} and {LABEL_KEY!r} in the batch; import ved_data.policy "
                "(--policy.discover_packages_path=ved_data.policy) so lerobot's processors pass them through"
            )
        device = self.xyz_center.device
        cloud = batch[CLOUD_KEY].to(device=device, dtype=torch.float32)
        labels = batch[LABEL_KEY].to(device=device).long()
        batch_size = cloud.shape[0]
        cloud = cloud.reshape(batch_size, -1, POINT_CHANNELS)
        labels = labels.reshape(batch_size, -1)
        index = select_points(labels, self.config.max_points, self.training)
        points = torch.gather(cloud, 1, index[..., None].expand(-1, -1, POINT_CHANNELS))
        chosen = torch.gather(labels, 1, index)
        parts = [points[..., :3] - self.xyz_center]
        if self.config.use_color:
            parts.append(points[..., 3:6])
        parts += [(chosen == LABEL_SCENE).float()[..., None], (chosen == LABEL_CER).float()[..., None]]
        encoded = self.encoder(torch.cat(parts, dim=-1), chosen > 0)
        if self.config.use_state:
            encoded = torch.cat([encoded, batch[OBS_STATE].to(device=device, dtype=torch.float32)], dim=-1)
        return encoded

    def _chunk(self, batch: dict[str, Tensor]) -> Tensor:
        """(B, chunk, 10) normalized actions."""
        out = self.head(self._features(batch))
        return out.reshape(out.shape[0], self.config.chunk_size, ACTION_DIM)

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        predicted = self._chunk(batch)
        target = batch[ACTION]
        error = (predicted - target).abs()
        if "action_is_pad" in batch:
            keep = ~batch["action_is_pad"].bool()
            error = error * keep[..., None]
            loss = error.sum() / (keep.sum().clamp(min=1) * ACTION_DIM)
        else:
            loss = error.mean()
        return loss, {"l1_loss": float(loss.detach())}

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        self.eval()
        return self._chunk(batch)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        if not self._queue:
            chunk = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]
            self._queue.extend(chunk.transpose(0, 1))
        return self._queue.popleft()
