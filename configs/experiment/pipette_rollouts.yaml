# Pipette with the world model and verifiers trained on the 50 demonstrations plus 250 rollouts of five
# checkpoints of the 10 000-step base policy (the paper's world-model data, App. A). The demonstrations never
# drop the dropper; the base policy does, after a gripper command dips below the bulb's contact point
# (benchmarks/bench_hold.py), so only rollouts show the world model what a drop looks like.
# The base policy is the finished run of pipette_bundle.yaml with --base_steps=10000 in the same root:
#   lerobot-vital-experiment --config_path=configs/experiment/pipette_rollouts.yaml --root=<that root>
# Results in benchmarks/results/pipette_rollouts: no better than the demonstration-trained models (README).
root: outputs/vital_sim_pipette
tasks: [pipette]
stages: [demos, base, rollouts, wm_data, world_model, verifiers, eval_models, eval, report]
methods: [base, visual_lookahead_8, visual_lookahead_16, tactile_sampling, tactile_guidance, naive_fusion, vital]
image_size: 64
num_demos: 50
rollout_checkpoints: 5
rollouts_per_checkpoint: 50
rollout_steps: [4000, 6000, 7500, 9000, 10000]
base_steps: 10000
base_args: [--policy.crop_ratio=1.0]
base_batch_size: 32
base_save_freq: 250
world_model_config: configs/world_model/sim.yaml
world_model_ablations: []
world_model_args: [--num_val_episodes=10, --autoencoder.steps=300, --dynamics.steps=1200]
verifier_args: [--num_val_episodes=10]
trials_per_goal: 10
eval_jobs: 2
num_candidates: 10
num_threads: 1
bundle_dir: checkpoints/vital_sim
results_dir: benchmarks/results/pipette_rollouts
