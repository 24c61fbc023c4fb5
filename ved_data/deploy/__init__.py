"""Deployment: a running robot's observations canonicalized exactly as the training export made its data.

`LiveCanonicalizer` turns one RGB-D frame and the robot's state into the policy's observation;
`CanonicalizeObservationStep` offers it as a step of LeRobot's processor pipelines.
"""

from ved_data.deploy.canonicalizer import DEPLOY_MODES, LiveCanonicalizer

__all__ = ["DEPLOY_MODES", "LiveCanonicalizer"]
