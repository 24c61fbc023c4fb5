"""Run a trained policy on recorded robot frames through the live canonicalizer, as a LeRobot processor step.

The recorded frames stand in for a live robot: each is turned into the observation a LeRobot robot's
`get_observation()` returns (`cam` RGB, `cam_depth` uint16 mm, `<joint>.pos`), canonicalized by
`CanonicalizeObservationStep` inside lerobot's `RobotProcessorPipeline`, and given to the policy,
whose absolute action (camera frame, `[x, y, z, 6-D rotation, width]`) is printed. On a robot, the
same pipeline wraps `robot.get_observation()`.

    python examples/deploy_policy.py --dataset TRAINING_DATASET --recorded ROBOT_LEROBOT_DATASET \\
        --extrinsics T_cam_base.json [--policy ved_data.reference_policies:task_following | CHECKPOINT/pretrained_model]

`--policy` takes what `ved-data diagnose` takes: a LeRobot pretrained policy folder, or
`module:function` (the default is the reference policy fitted on the training dataset).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any, Iterator

import numpy as np

logger = logging.getLogger("deploy_policy")


def recorded_observations(recorded: Path, camera_key: str = "observation.images.cam") -> Iterator[dict[str, Any]]:
    """The recorded robot dataset's frames as LeRobot robot observations (what `get_observation()` gives)."""
    from ved_data.robot.episodes import RobotSource, open_robot_dataset, read_robot_episode

    source = RobotSource(Path(recorded), camera_key=camera_key)
    dataset = open_robot_dataset(source)
    names = dataset.meta.features[source.joints_key]["names"]
    for episode_index in range(dataset.meta.total_episodes):
        episode = read_robot_episode(dataset, source, episode_index)
        for color, depth, joints in zip(episode.colors, episode.depths, episode.joints):
            observation: dict[str, Any] = {"cam": color, "cam_depth": np.round(depth * 1000).astype(np.uint16)[:, :, None]}
            observation.update({f"{name}.pos": float(q) for name, q in zip(names, joints)})
            yield observation


def run(dataset: Path, recorded: Path, T_cam_base: np.ndarray, policy_spec: str, mode: str = "mask_cer",
        limit: int | None = None) -> list[np.ndarray]:
    """The policy's first absolute action for each recorded frame (at most `limit`)."""
    from lerobot.processor import RobotProcessorPipeline
    from lerobot.processor.converters import observation_to_transition, transition_to_observation

    from ved_data.augment.config import dataset_geometry, load_provenance
    from ved_data.deploy.processor import CanonicalizeObservationStep
    from ved_data.diagnose.policies import PolicyContext, first_action, load_policy
    from ved_data.export.frame_table import load_frame_table

    canonicalize = RobotProcessorPipeline(
        steps=[CanonicalizeObservationStep(dataset=str(dataset), mode=mode, T_cam_base=np.asarray(T_cam_base).tolist())],
        to_transition=observation_to_transition, to_output=transition_to_observation,
    )
    context = PolicyContext(Path(dataset), load_frame_table(dataset), dataset_geometry(load_provenance(dataset)))
    policy = load_policy(policy_spec, context)
    actions = []
    for number, observation in enumerate(recorded_observations(recorded)):
        if limit is not None and number >= limit:
            break
        action = first_action(policy(canonicalize(observation)))
        logger.info("frame %d: action xyz %s width %.3f", number, np.round(action[:3], 3).tolist(), action[9])
        actions.append(action)
    return actions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", type=Path, required=True, help="the training dataset (a ved-data export)")
    parser.add_argument("--recorded", type=Path, required=True, help="a LeRobot dataset of robot frames with depth and joints")
    parser.add_argument("--extrinsics", type=Path, required=True, help="JSON file with the 4x4 robot base pose in the camera")
    parser.add_argument("--policy", default="ved_data.reference_policies:task_following")
    parser.add_argument("--mode", default="mask_cer", choices=["mask_cer", "cer_only"])
    parser.add_argument("--limit", type=int, default=None)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    T_cam_base = np.asarray(json.loads(args.extrinsics.read_text()), dtype=np.float64)
    actions = run(args.dataset, args.recorded, T_cam_base, args.policy, args.mode, args.limit)
    print(json.dumps({"frames": len(actions), "actions": [a.round(4).tolist() for a in actions]}))


if __name__ == "__main__":
    main()
