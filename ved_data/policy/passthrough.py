"""Let lerobot's processors carry `point_cloud` and `point_cloud_label` to the policy.

Why: lerobot turns a batch into a transition with `batch_to_transition`, which keeps only
`observation.*`, `action`, the `*_is_pad` flags and a fixed list of metadata keys
(`lerobot.processor.converters._COMPLEMENTARY_KEYS`); everything else is dropped before the
policy sees it. ved-data's cloud sits outside `observation.*` on purpose (image and state policies
would take it as a 100k-wide state and normalize it), so `install()` appends the two cloud keys to
that list: they then travel as complementary data, moved to the device with the rest, never
normalized. Idempotent; the installed lerobot is checked for the list it extends.
TODO: drop this once lerobot lets a policy declare extra batch keys.
"""

from __future__ import annotations

import logging

logger = logging.getLogger(__name__)

CLOUD_KEYS = ("point_cloud", "point_cloud_label")


def install() -> bool:
    """Add the cloud keys to lerobot's complementary keys; True when they are (now) carried."""
    from lerobot.processor import converters

    keys = getattr(converters, "_COMPLEMENTARY_KEYS", None)
    if not isinstance(keys, tuple) or not hasattr(converters, "_extract_complementary_data"):
        logger.warning("this lerobot has no converters._COMPLEMENTARY_KEYS; ved_pointnet cannot receive the point cloud")
        return False
    missing = tuple(k for k in CLOUD_KEYS if k not in keys)
    if missing:
        converters._COMPLEMENTARY_KEYS = keys + missing
    return True
