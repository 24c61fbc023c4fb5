"""`lerobot-train` with configuration-decorrelation augmentation: lerobot's own training loop, one hook.

    python -m ved_data.policy.train --augment.p=0.5 --augment.seed=0 \\
        --policy.type=ved_pointnet --dataset.repo_id=... --dataset.root=... --steps=...

Every argument that does not start with `--augment.` goes to `lerobot-train` unchanged. The hook
replaces the train dataset lerobot builds (`make_train_eval_datasets`, looked up by the training
script at call time) with a `TrainingAugmentedDataset` around it; the eval split, the policy, the
optimizer, checkpoints and logging are lerobot's. `--augment.<field>` sets any `AugmentConfig`
field (paper defaults otherwise: p = 0.5, ≤ 60°, 0.02 m and 0.15 rad per recovery step);
`--augment.p=0` trains without augmentation through the same path. The plugin package is imported
here, so `--policy.discover_packages_path` is not needed.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable, Sequence
from typing import Any

from ved_data.augment.config import AugmentConfig, AugmentError, load_dataset_geometry
from ved_data.augment.transform import ConfigDecorrelationAugment

logger = logging.getLogger(__name__)

AUGMENT_PREFIX = "--augment."
SEED_FIELD = "seed"


def split_augment_args(argv: Sequence[str]) -> tuple[AugmentConfig, int, list[str]]:
    """(AugmentConfig, augmentation seed, the remaining lerobot-train arguments) from a command line."""
    fields: dict[str, str] = {}
    rest: list[str] = []
    args = list(argv)
    i = 0
    while i < len(args):
        arg = args[i]
        if arg.startswith(AUGMENT_PREFIX):
            name, sep, value = arg[len(AUGMENT_PREFIX):].partition("=")
            if not sep:
                if i + 1 >= len(args):
                    raise AugmentError(f"{arg}: missing value")
                i += 1
                value = args[i]
            fields[name] = value
        else:
            rest.append(arg)
        i += 1
    seed = int(fields.pop(SEED_FIELD, 0))
    unknown = sorted(set(fields) - set(AugmentConfig.model_fields))
    if unknown:
        raise AugmentError(f"unknown --augment. option(s) {', '.join(unknown)}; known: {', '.join([SEED_FIELD, *AugmentConfig.model_fields])}")
    return AugmentConfig.model_validate(fields), seed, rest


def augmenting(make_datasets: Callable[[Any], tuple[Any, Any]], config: AugmentConfig, seed: int) -> Callable[[Any], tuple[Any, Any]]:
    """`make_train_eval_datasets` with the train dataset wrapped for augmentation (eval left as it is)."""
    from ved_data.policy.augmented_training import TrainingAugmentedDataset

    def make(cfg: Any) -> tuple[Any, Any]:
        train, evaluation = make_datasets(cfg)
        root = getattr(train, "root", None)
        if root is None:
            raise AugmentError("augmentation needs one local ved-data dataset (--dataset.root), not a multi-dataset")
        augment = ConfigDecorrelationAugment(load_dataset_geometry(root), config)
        logger.info("configuration-decorrelation augmentation: p=%.2f, seed=%d, on %s", config.p, seed, root)
        return TrainingAugmentedDataset(train, augment, seed=seed), evaluation

    return make


def main(argv: Sequence[str] | None = None) -> None:
    """Run lerobot's training script with the augmentation hook installed."""
    import ved_data.policy  # noqa: F401  registers ved_pointnet, lets the cloud through, reading fixes
    from lerobot.scripts import lerobot_train

    config, seed, rest = split_augment_args(sys.argv[1:] if argv is None else argv)
    original = lerobot_train.make_train_eval_datasets
    lerobot_train.make_train_eval_datasets = augmenting(original, config, seed)
    saved_argv = sys.argv
    sys.argv = [saved_argv[0], *rest]
    try:
        lerobot_train.main()
    finally:
        sys.argv = saved_argv
        lerobot_train.make_train_eval_datasets = original


if __name__ == "__main__":
    main()
