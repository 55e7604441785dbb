# Wiping with the world model and verifiers trained on the 50 demonstrations plus 250 rollouts of five
# base-policy checkpoints (the paper's world-model data): six times the demonstrations' frames, so four
# times wipe_bundle.yaml's 600 dynamics steps. Results in benchmarks/results/wipe_rollouts_v2:
#   lerobot-vital-experiment --config_path=configs/experiment/wipe_rollouts.yaml
# The rollout checkpoints are fixed steps of the base run, so a longer base schedule does not move them.
# The first run of this config (benchmarks/results/wipe_rollouts) had 600 dynamics steps and the plain L1
# decoder loss: --world_model_args='[--num_val_episodes=10,--autoencoder.steps=300,--dynamics.steps=600,
# --autoencoder.foreground_weight=0]' --results_dir=benchmarks/results/wipe_rollouts
root: outputs/vital_sim_wipe
tasks: [wipe]
stages: [demos, base, rollouts, wm_data, world_model, verifiers, eval_models, eval, report]
methods: [base, visual_lookahead_8, visual_lookahead_16, tactile_sampling, tactile_guidance, naive_fusion, vital]
image_size: 64
num_demos: 50
rollout_checkpoints: 5
rollouts_per_checkpoint: 50
rollout_steps: [250, 1000, 1750, 2500, 3000]
base_steps: 12000
base_batch_size: 32
base_save_freq: 250
world_model_config: configs/world_model/sim.yaml
world_model_ablations: []
world_model_args: [--num_val_episodes=10, --autoencoder.steps=300, --dynamics.steps=2400]
verifier_args: [--num_val_episodes=10]
trials_per_goal: 10
eval_jobs: 2
num_candidates: 10
num_threads: 1
bundle_dir: checkpoints/vital_sim
results_dir: benchmarks/results/wipe_rollouts_v2
