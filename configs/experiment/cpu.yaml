# The paper's protocol on all three tasks, with the schedules of wipe_rollouts.yaml sized for a 2-core CPU:
# 50 demonstrations, a 12 000-step base policy, 250 rollouts of its checkpoints 250 / 1000 / 1750 / 2500 /
# 3000, the world model and verifiers on demos + rollouts, every method at 10 trials per goal.
#   lerobot-vital-experiment --config_path=configs/experiment/cpu.yaml
# Tasks run one after another; to use both cores on two tasks, run one process per task:
#   lerobot-vital-experiment --config_path=configs/experiment/cpu.yaml --tasks='[insertion]'
# On a GPU add --device=cuda. The base policy of one task is about 7 hours of one CPU core.
root: outputs/vital_sim
tasks: [wipe, insertion, pipette]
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
world_model_args: [--num_val_episodes=10, --autoencoder.steps=300, --dynamics.steps=600]
verifier_args: [--num_val_episodes=10]
trials_per_goal: 10
eval_jobs: 2
num_candidates: 10
num_threads: 1
results_dir: benchmarks/results/cpu
