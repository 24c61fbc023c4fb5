"""Turning a policy spec into a callable `observation dict -> absolute action (10,)`.

A spec is either
- `module:name` — a callable `(obs) -> (10,) or (chunk, 10)` absolute action(s); or, when the
  object is marked with `@policy_factory`, a factory called once with the `PolicyContext` (the
  dataset being diagnosed) that returns such a callable (the reference policies need the dataset);
- a folder holding a LeRobot pretrained policy (`config.json` + weights, e.g. a `lerobot-train`
  checkpoint's `pretrained_model/`), loaded with lerobot's own factory and processors.

A chunk's first action is the prediction â (the paper's diagnostic compares one absolute action).
"""

from __future__ import annotations

import importlib
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ved_data.augment.config import DatasetGeometry
from ved_data.errors import VedError
from ved_data.export.frame_table import FrameTable

logger = logging.getLogger(__name__)

Policy = Callable[[dict[str, Any]], Any]
FACTORY_MARK = "__ved_policy_factory__"
LEROBOT_CONFIG_FILE = "config.json"
CLOUD_KEYS = ("point_cloud", "point_cloud_label")


class PolicyLoadError(VedError, ValueError):
    """A policy spec names nothing loadable, or the policy returns something that is not an action."""


@dataclass
class PolicyContext:
    """What a policy factory may use: the dataset under diagnosis."""

    dataset_root: Path
    table: FrameTable
    geometry: DatasetGeometry


def policy_factory(function: Callable[[PolicyContext], Policy]) -> Callable[[PolicyContext], Policy]:
    """Mark `function(context) -> policy` as a factory for `load_policy`."""
    setattr(function, FACTORY_MARK, True)
    return function


def first_action(prediction: Any) -> np.ndarray:
    """(10,) float64 from a policy output (10,), (chunk, 10) or (1, chunk, 10) (tensor or array)."""
    array = prediction.detach().cpu().numpy() if hasattr(prediction, "detach") else np.asarray(prediction)
    array = np.asarray(array, dtype=np.float64)
    while array.ndim > 1:
        array = array[0]
    if array.shape != (10,):
        raise PolicyLoadError(f"the policy must return an absolute action (10,) or a chunk (H, 10), got shape {np.shape(prediction)}")
    return array


def load_policy(spec: str, context: PolicyContext) -> Policy:
    """The policy named by `spec` (see the module docstring)."""
    path = Path(spec)
    if path.is_dir():
        if not (path / LEROBOT_CONFIG_FILE).is_file():
            raise PolicyLoadError(f"{path}: a policy folder needs lerobot's {LEROBOT_CONFIG_FILE} (use a checkpoint's pretrained_model/)")
        return LeRobotPolicy(path)
    if ":" not in spec:
        raise PolicyLoadError(f"policy {spec!r}: give module:function or a LeRobot pretrained policy folder")
    module_name, _, attribute = spec.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise PolicyLoadError(f"policy {spec!r}: cannot import {module_name!r} ({error})") from error
    target = getattr(module, attribute, None)
    if target is None or not callable(target):
        raise PolicyLoadError(f"policy {spec!r}: {module_name} has no callable {attribute!r}")
    return target(context) if getattr(target, FACTORY_MARK, False) else target


class LeRobotPolicy:
    """A lerobot pretrained policy as `obs -> (chunk, 10)` absolute actions (un-normalized by its postprocessor)."""

    def __init__(self, path: Path, device: str = "cpu") -> None:
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        import ved_data.policy  # noqa: F401  registers ved_pointnet and lets the cloud through lerobot's processors

        self.config = PreTrainedConfig.from_pretrained(str(path))
        self.config.device = device
        self.policy = get_policy_class(self.config.type).from_pretrained(str(path), config=self.config)
        self.policy.eval()
        self.preprocess, self.postprocess = make_pre_post_processors(self.config, pretrained_path=str(path))
        self.input_keys = list(self.config.input_features)

    def __call__(self, obs: dict[str, Any]) -> np.ndarray:
        import torch

        missing = [k for k in self.input_keys if k not in obs]
        if missing:
            raise PolicyLoadError(f"the policy needs {', '.join(missing)}, which the diagnostic observation lacks (try --rgb composite)")
        # Every observation.* key goes in, not only the policy's inputs: lerobot's processors need an
        # observation even for a policy whose only input is the cloud, which sits outside lerobot's
        # features (a point-cloud policy reads it beside them) and is passed when present.
        extra = [k for k in obs if (k.startswith("observation.") or k in CLOUD_KEYS) and k not in self.input_keys]
        keys = self.input_keys + extra
        batch: dict[str, Any] = {k: torch.as_tensor(np.asarray(obs[k]))[None] for k in keys}
        batch["task"] = [obs.get("task", "")]
        with torch.no_grad():
            self.policy.reset()
            chunk = self.policy.predict_action_chunk(self.preprocess(batch))
            chunk = self.postprocess(chunk)
        return chunk[0].detach().cpu().numpy()
