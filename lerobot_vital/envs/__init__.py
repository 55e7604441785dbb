"""Simulated visuo-tactile benchmark: wipe, insertion and pipette transfer with a GelSight-like fingertip.

Importing this package is cheap (no MuJoCo import, no rendering): it registers the gymnasium ids
`lerobot_vital/<task>-v0` and the LeRobot env type `vital_sim` (`--env.type=vital_sim --env.task=wipe`).
"""

import gymnasium as gym

from lerobot_vital.envs.configuration_vital_sim import VitalSimEnvConfig
from lerobot_vital.envs.tasks import GOALS, INSTRUCTIONS, TASKS, ContactState

GYM_NAMESPACE = "lerobot_vital"


def gym_id(task: str) -> str:
    """Gymnasium id of a task, e.g. `lerobot_vital/wipe-v0`."""
    return f"{GYM_NAMESPACE}/{task}-v0"


for _task in TASKS:
    if gym_id(_task) not in gym.registry:
        gym.register(
            id=gym_id(_task),
            entry_point="lerobot_vital.envs.vital_sim_env:VitalSimEnv",
            kwargs={"task": _task},
        )

__all__ = ["GOALS", "INSTRUCTIONS", "TASKS", "ContactState", "VitalSimEnvConfig", "gym_id"]
