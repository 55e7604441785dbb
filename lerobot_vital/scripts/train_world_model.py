"""``lerobot-vital-train-world-model``: train the visuo-tactile latent world model from a LeRobotDataset.

    lerobot-vital-train-world-model --config_path configs/world_model/sim.yaml \
        --dataset_root data/vital_sim --output_dir outputs/wm_sim

Re-running the same command resumes every stage (caches and checkpoints) where it stopped.
"""

import json

import draccus

from lerobot_vital.scripts._cli import run_cli
from lerobot_vital.world_model.pipeline import TrainWorldModelConfig, run_training


@draccus.wrap()
def train(cfg: TrainWorldModelConfig) -> None:
    _, info = run_training(cfg)
    print(json.dumps({k: v for k, v in info.items() if k not in ("train_episodes",)}, indent=2))


def main() -> None:
    run_cli(train, "lerobot-vital-train-world-model")


if __name__ == "__main__":
    main()
