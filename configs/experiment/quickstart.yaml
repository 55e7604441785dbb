# A reduced run of the experiment for a first look on a 2-core machine: wiping only, base vs ViTaL,
# 10 trials per goal, short training schedules. It exercises every stage of the pipeline; the
# paper-scale numbers come from configs/experiment/paper.yaml.
root: outputs/quickstart
tasks: [wipe]
stages: [demos, base, rollouts, wm_data, world_model, verifiers, eval, report]
methods: [base, vital]
image_size: 64
num_demos: 20
rollouts_per_checkpoint: 5
rollout_checkpoints: 2
base_steps: 300
base_batch_size: 32
base_save_freq: 150
world_model_config: configs/world_model/sim.yaml
world_model_args: [--autoencoder.steps=300, --dynamics.steps=300, --num_val_episodes=4]
verifier_args: [--progress.steps=300, --tactile.steps=300, --num_val_episodes=4]
trials_per_goal: 10
num_candidates: 10
results_dir: outputs/quickstart/results
