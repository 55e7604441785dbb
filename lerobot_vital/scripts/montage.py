"""Render a montage PNG per task: front, wrist and tactile rows over one scripted episode.

lerobot-vital-montage --out_dir=docs/images --tasks='[wipe, insertion, pipette]'
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import draccus
import numpy as np
from tqdm import tqdm

from lerobot_vital.envs.tasks import GOALS, TASKS


@dataclass
class MontageConfig:
    """Options of `lerobot-vital-montage`.

    Attributes:
        tasks: tasks to render, one PNG each (`<out_dir>/vital_sim_<task>.png`).
        goal: goal per episode (`random` uses the first goal of each task).
        quality: scripted expert quality (`good`, or e.g. `too_light` to show a failure).
        image_size: side of each camera tile before upscaling.
        columns: frames sampled evenly over the episode.
        scale: integer upscaling of the tiles (nearest neighbour).
        seed: episode seed.
        out_dir: where the PNGs go.
    """

    tasks: list[str] = field(default_factory=lambda: list(TASKS))
    goal: str = "random"
    quality: str = "good"
    image_size: int = 96
    columns: int = 8
    scale: int = 2
    seed: int = 0
    out_dir: str = "outputs/montage"

    def __post_init__(self):
        for task in self.tasks:
            if task not in TASKS:
                raise ValueError(f"tasks: {task!r} is not one of {TASKS}")
        if self.columns < 2:
            raise ValueError(f"columns={self.columns}: must be >= 2")
        if self.scale < 1:
            raise ValueError(f"scale={self.scale}: must be >= 1")


def episode_frames(task: str, goal: str, quality: str, image_size: int, seed: int) -> tuple[list[dict], str]:
    """Observations of one scripted episode (until success or the step limit) and its instruction."""
    from lerobot_vital.envs.experts import expert_episode
    from lerobot_vital.envs.vital_sim_env import VitalSimEnv

    env = VitalSimEnv(task, GOALS[task][0] if goal == "random" else goal, image_size)
    frames = [obs["pixels"] for obs, _ in expert_episode(env, quality, seed)]
    instruction = env.task_description
    env.close()
    return frames, instruction


def montage(frames: list[dict], columns: int, scale: int) -> np.ndarray:
    """(3 * S * scale, columns * S * scale, 3) grid: rows front / wrist / gelsight, columns over time."""
    picks = np.linspace(0, len(frames) - 1, columns).round().astype(int)
    rows = [np.concatenate([frames[i][cam] for i in picks], axis=1) for cam in ("front", "wrist", "gelsight")]
    grid = np.concatenate(rows, axis=0)
    return grid.repeat(scale, axis=0).repeat(scale, axis=1)


def main(args: list[str] | None = None) -> None:
    from PIL import Image

    logging.basicConfig(level=logging.INFO)
    cfg = draccus.parse(config_class=MontageConfig, args=args)
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for task in tqdm(cfg.tasks, desc="montage", unit="task"):
        frames, instruction = episode_frames(task, cfg.goal, cfg.quality, cfg.image_size, cfg.seed)
        path = out / f"vital_sim_{task}.png"
        Image.fromarray(montage(frames, cfg.columns, cfg.scale)).save(path)
        logging.info("%s (%d steps, %r) -> %s", task, len(frames) - 1, instruction, path)


if __name__ == "__main__":
    main()
