"""A small text-conditioned progress / success reward model (LeRobot reward type ``vital_progress``)."""

from lerobot_vital.verifiers.progress.configuration_progress import VitalProgressConfig
from lerobot_vital.verifiers.progress.modeling_progress import VitalProgressRewardModel

__all__ = ["VitalProgressConfig", "VitalProgressRewardModel"]
