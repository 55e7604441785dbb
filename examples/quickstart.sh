#!/usr/bin/env bash
# Install the project into ./.venv and run the reduced experiment on the simulated wiping task
# (base policy vs ViTaL, 10 trials per goal), then print the success table.
source "$(dirname "$0")/_python.sh"
.venv/bin/lerobot-vital-experiment --config_path=configs/experiment/quickstart.yaml "$@"
