"""LeRobot env config for the ViTaL simulation benchmark (`--env.type=vital_sim`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs.configs import EnvConfig
from lerobot.utils.constants import ACTION, OBS_IMAGES, OBS_STATE

from lerobot_vital.envs.tasks import DEFAULT_EPISODE_LENGTH, GOALS, TASKS

CAMERAS = ("front", "wrist", "gelsight")
STATE_DIM = 8  # tcp xyz, quaternion wxyz, gripper width
ACTION_NAMES = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")
ACTION_DIM = len(ACTION_NAMES)


@EnvConfig.register_subclass("vital_sim")
@dataclass
class VitalSimEnvConfig(EnvConfig):
    """Simulated visuo-tactile tasks of ViTaL (App. A of the paper), rendered offscreen on the CPU.

    Observations reach a policy as `observation.images.front`, `observation.images.wrist`,
    `observation.images.gelsight` ((3, S, S) after LeRobot's preprocessing) and `observation.state` (8,);
    actions are (7,) in [-1, 1]. The instruction of each episode is the env's `task_description`.

    Attributes:
        task: `wipe`, `insertion` or `pipette`.
        goal: commanded goal, or `random` to draw one per episode. wipe: `orange` | `black`; insertion:
            `left` | `right` (top holes); pipette: `yellow` | `blue`.
        image_size: side S (pixels) of the square front, wrist and tactile images.
        episode_length: step limit; None uses the task default (wipe 150, insertion 150, pipette 240).
        fps: control rate (Hz); fixed by the simulator's 25 Hz control loop.
        render_mode: `rgb_array` (front | wrist | tactile side by side, for lerobot-eval videos).
        episode_log: JSON-lines file that receives one record per finished episode (seed, goal, visual /
            contact / overall success, progress, and progress (wiping: erased share) every 10 steps and at
            the last), since lerobot-eval's `eval_info.json` keeps only success.
    """

    task: str = "wipe"
    goal: str = "random"
    image_size: int = 96
    episode_length: int | None = None
    fps: int = 25
    render_mode: str = "rgb_array"
    episode_log: str | None = None
    features: dict[str, PolicyFeature] = field(default_factory=dict)
    features_map: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        if self.task not in TASKS:
            raise ValueError(f"env.task={self.task!r}: expected one of {TASKS}")
        if self.goal != "random" and self.goal not in GOALS[self.task]:
            raise ValueError(
                f"env.goal={self.goal!r}: expected 'random' or one of {GOALS[self.task]} for task {self.task!r}"
            )
        if self.image_size < 16:
            raise ValueError(f"env.image_size={self.image_size}: must be >= 16")
        if self.episode_length is None:
            self.episode_length = DEFAULT_EPISODE_LENGTH[self.task]
        if self.episode_length <= 0:
            raise ValueError(f"env.episode_length={self.episode_length}: must be positive")
        if self.fps != 25:
            raise ValueError(f"env.fps={self.fps}: the simulator runs its control loop at 25 Hz")
        s = self.image_size
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,)),
            **{f"pixels/{cam}": PolicyFeature(type=FeatureType.VISUAL, shape=(s, s, 3)) for cam in CAMERAS},
        }
        self.features_map = {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            **{f"pixels/{cam}": f"{OBS_IMAGES}.{cam}" for cam in CAMERAS},
        }

    @property
    def package_name(self) -> str:
        return "lerobot_vital.envs"

    @property
    def gym_id(self) -> str:
        return f"lerobot_vital/{self.task}-v0"

    @property
    def gym_kwargs(self) -> dict:
        return {
            "goal": self.goal,
            "image_size": self.image_size,
            "episode_length": self.episode_length,
            "render_mode": self.render_mode,
            "episode_log": self.episode_log,
            "max_episode_steps": self.episode_length,
        }
