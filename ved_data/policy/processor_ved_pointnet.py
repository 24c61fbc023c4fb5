"""lerobot's default processors for `ved_pointnet`: normalize state and action, un-normalize predicted actions.

The cloud is not normalized (metres and [0, 1] colours, centred inside the model); it reaches the
policy only because `ved_data.policy.passthrough` lets lerobot's batch conversion keep it.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import PolicyAction, PolicyProcessorPipeline, make_default_pre_post_processors

from ved_data.policy.configuration_ved_pointnet import VedPointNetConfig


def make_ved_pointnet_pre_post_processors(
    config: VedPointNetConfig,
    dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None,
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    return make_default_pre_post_processors(config, dataset_stats, normalizer_device=config.device)
