"""``lerobot-vital-experiment``: the paper's experiment on the simulated benchmark, resumable stage by stage.

    lerobot-vital-experiment --tasks='[wipe]' --stages='[demos,base]'
    lerobot-vital-experiment --tasks='[wipe]' --stages='[eval,report]' --methods='[base,vital]'

See ``lerobot_vital.experiment.pipeline`` for the stages and their outputs.
"""

import draccus

from lerobot_vital.experiment.pipeline import ExperimentConfig, run_experiment
from lerobot_vital.scripts._cli import run_cli


@draccus.wrap()
def experiment(cfg: ExperimentConfig) -> None:
    run_experiment(cfg)


def main() -> None:
    run_cli(experiment, "lerobot-vital-experiment")


if __name__ == "__main__":
    main()
