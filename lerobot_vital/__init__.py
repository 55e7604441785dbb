"""lerobot-vital: inference-time steering of LeRobot diffusion policies with vision and touch (ViTaL).

Importing the package registers its LeRobot extensions: the ``vital_steered`` policy config, the
``vital_sim`` env config and the reward model configs. Heavy modules load on first use.
"""

import lerobot_vital.envs  # noqa: F401  - registers the `vital_sim` env type and gymnasium ids
from lerobot_vital.policies.vital_steered.configuration_vital_steered import VitalSteeredConfig
from lerobot_vital.verifiers.progress.configuration_progress import VitalProgressConfig  # noqa: F401

__version__ = "0.1.0"
__all__ = ["VitalSteeredConfig", "VitalSteeredPolicy"]


def __getattr__(name: str):
    if name == "VitalSteeredPolicy":
        from lerobot_vital.policies.vital_steered.modeling_vital_steered import VitalSteeredPolicy

        return VitalSteeredPolicy
    raise AttributeError(f"module 'lerobot_vital' has no attribute {name!r}")
