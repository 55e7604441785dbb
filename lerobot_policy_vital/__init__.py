"""LeRobot plugin discovery entry: importing this registers the vital_steered policy, env and rewards."""

import lerobot_vital  # noqa: F401
