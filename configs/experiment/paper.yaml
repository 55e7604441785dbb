# The paper's protocol on the simulated benchmark: 3 tasks, 50 demonstrations, ~250 policy rollouts,
# every method at 10 trials per goal. Hours on a CPU; use --device=cuda where a GPU is available.
root: outputs/vital_sim
tasks: [wipe, insertion, pipette]
methods: [base, visual_lookahead_8, visual_lookahead_16, tactile_sampling, tactile_guidance, naive_fusion, vital,
          base_vt, vital_vt]
image_size: 64
num_demos: 50
rollouts_per_checkpoint: 50
rollout_checkpoints: 5
base_steps: 30000
base_batch_size: 32
base_save_freq: 250
world_model_config: configs/world_model/sim.yaml
trials_per_goal: 10
num_candidates: 10
results_dir: benchmarks/results
