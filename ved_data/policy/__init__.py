"""`ved_pointnet`, a reference point-cloud policy for ved-data datasets, as a lerobot policy plugin.

Train it with lerobot's own trainer; the plugin flag imports this package (registering the policy
type, letting the cloud through lerobot's processors, and installing ved-data's reading fixes)::

    lerobot-train --policy.discover_packages_path=ved_data.policy --policy.type=ved_pointnet \\
        --dataset.repo_id=ved-data/pour_balls_mask_cer_gripper --dataset.root=PATH \\
        --policy.push_to_hub=false --steps=2000 --batch_size=16

With configuration-decorrelation augmentation, the same command through `ved_data.policy.train`
(`python -m ved_data.policy.train --augment.p=0.5 ...lerobot-train arguments...`).
Loading a checkpoint elsewhere (`lerobot-eval`, `ved-data diagnose`) needs this package imported too.
"""

from ved_data.export.lerobot_reading import install as _install_reading_fixes
from ved_data.policy import passthrough
from ved_data.policy.configuration_ved_pointnet import POLICY_TYPE, VedPointNetConfig

CLOUD_PASSTHROUGH = passthrough.install()
READING_FIXES = _install_reading_fixes()

__all__ = ["POLICY_TYPE", "VedPointNetConfig"]
