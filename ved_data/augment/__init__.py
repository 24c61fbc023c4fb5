"""Configuration-decorrelation augmentation (paper §"Configuration-Decorrelation Augmentation").

Public API:
- `AugmentConfig` — the method's settings (paper defaults);
- `ConfigDecorrelationAugment` — the per-sample transform `(item, rng) -> (item, outcome)`;
- `AugmentedDataset`, `open_augmented_dataset` — the on-the-fly wrapper for DataLoaders;
- `recovery_trajectory`, `recovery_action_chunk`, `perturb_pose` — the pure geometry;
- `materialize_augmented` — the offline `ved-data augment`;
- `bench_augment` — per-sample cost, for `ved-data bench augment`.
"""

from ved_data.augment.bench import bench_augment
from ved_data.augment.config import AugmentConfig, AugmentError, DatasetGeometry, load_dataset_geometry
from ved_data.augment.dataset import AugmentedDataset, open_augmented_dataset, sample_rng
from ved_data.augment.materialize import MaterializeSummary, materialize_augmented
from ved_data.augment.recovery import perturb_pose, recovery_action_chunk, recovery_steps, recovery_trajectory, sample_perturbation
from ved_data.augment.transform import AugmentOutcome, ConfigDecorrelationAugment, Perturbation, pose_from_cer, replace_cer_points

__all__ = [
    "AugmentConfig", "AugmentError", "AugmentOutcome", "AugmentedDataset", "ConfigDecorrelationAugment",
    "DatasetGeometry", "MaterializeSummary", "Perturbation", "bench_augment", "load_dataset_geometry",
    "materialize_augmented", "open_augmented_dataset",
    "perturb_pose", "pose_from_cer", "recovery_action_chunk", "recovery_steps", "recovery_trajectory",
    "replace_cer_points", "sample_perturbation", "sample_rng",
]
