"""`AugmentedDataset` shaped for lerobot's training loop: what `lerobot-train` reads of its dataset, delegated.

Why a subclass: lerobot's loop reads more than `__getitem__` / `__len__` from its dataset (`meta`
for the policy's features and normalization stats, `episodes`, `num_frames`,
`absolute_to_relative_idx` for its sampler); those come from the wrapped `LeRobotDataset`.

Two differences from `AugmentedDataset`:
- **Fresh perturbations every epoch without `set_epoch`.** lerobot's loop never tells its dataset
  the epoch (it cycles the DataLoader), so the k-th read of sample i in this process draws with
  `sample_rng(seed, k, i)`: reproducible for a given seed and `--num_workers=0`; with workers, use
  `--persistent_workers=true` (forked non-persistent workers restart their counts every epoch).
- **The CER-free view is consumed, not trained on.** When the dataset carries
  `observation.images.<cam>_background` (exported with `--with-background`), the transform re-draws
  the RGB view from it; the background itself is removed from every sample and from the `meta`
  the policy is built from, so ACT or diffusion do not take it as a second camera.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
from collections import Counter
from typing import Any

from ved_data.augment.dataset import AugmentedDataset, sample_rng
from ved_data.augment.transform import AugmentOutcome, ConfigDecorrelationAugment

logger = logging.getLogger(__name__)

# What lerobot's training loop and factories read from a dataset besides items and length.
_DELEGATED = ("meta", "episodes", "num_frames", "num_episodes", "absolute_to_relative_idx", "root", "repo_id", "fps", "features", "hf_dataset")


class TrainingAugmentedDataset(AugmentedDataset):
    """On-the-fly configuration-decorrelation augmentation for `lerobot-train` (see the module docstring)."""

    def __init__(self, base: Any, augment: ConfigDecorrelationAugment, seed: int = 0) -> None:
        super().__init__(base, augment, seed)
        self._reads: Counter[int] = Counter()
        self._meta = _meta_without(base.meta, augment.background_key)

    @property
    def meta(self) -> Any:
        return self._meta

    def __getattr__(self, name: str) -> Any:
        # Only called for attributes not found normally; never for the wrapper's own state.
        if name in _DELEGATED and "base" in self.__dict__:
            return getattr(self.__dict__["base"], name)
        raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")

    def __getitem__(self, index: int) -> dict[str, Any]:
        index = int(index)
        draw = self._reads[index]
        self._reads[index] += 1
        self.set_epoch(draw)
        item = super().__getitem__(index)
        item.pop(self.augment.background_key, None)
        item.pop(self.augment.background_key + "_is_pad", None)
        return item


def _meta_without(meta: Any, key: str) -> Any:
    """A shallow copy of a `LeRobotDatasetMetadata` whose features lack `key` (the original is untouched)."""
    if key not in meta.features:
        return meta
    trimmed = copy.copy(meta)
    features = {k: v for k, v in meta.info.features.items() if k != key}
    trimmed.info = dataclasses.replace(meta.info, features=features)
    return trimmed


__all__ = ["AugmentOutcome", "TrainingAugmentedDataset", "sample_rng"]
