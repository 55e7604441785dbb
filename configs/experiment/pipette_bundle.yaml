# The pipette counterpart of insertion_bundle.yaml, with the same settings: 50 demonstrations, a 4000-step
# base policy without the random-crop augmentation, the joint world model with the tactile-only and
# vision-only ablations, the verifiers, all on the demonstrations alone; every method at 10 trials per goal.
#   lerobot-vital-experiment --config_path=configs/experiment/pipette_bundle.yaml
# The README's later pipette tables resume the same base run with --base_steps=10000 and --base_steps=16000.
# Its visuo-tactile base (App. G): --stages='[base_vt]' --base_steps=10000, evaluated with --methods='[base_vt,vital_vt]'.
# Base policy and models on the two cores at once (the second process needs no base policy):
#   lerobot-vital-experiment --config_path=configs/experiment/pipette_bundle.yaml --stages='[demos,base]'
#   lerobot-vital-experiment --config_path=configs/experiment/pipette_bundle.yaml --stages='[demos,world_model,ablations,verifiers,eval_models]'
# The latent head on a world model that has seen the dropper dropped (docs/pipette.md, last section), on a
# bundle of the visuo-tactile base (its bundle_dir holding pipette/ with base_policy/ that base):
#   lerobot-vital-experiment --config_path=configs/experiment/pipette_bundle.yaml --use_bundle=true \
#     --bundle_dir=<dir> --stages='[candidates,latent_verifier,bundle_latent]' --candidate_val_episodes=8 \
#     --candidate_episodes=20 --branch_world_model_steps=600 \
#     --branch_world_model_args='[--num_val_episodes=10,--dynamics.branch_fraction=0.5]'
root: outputs/vital_sim_pipette
tasks: [pipette]
stages: [demos, base, world_model, ablations, verifiers, eval_models, eval, report, bundle]
methods: [base, visual_lookahead_8, visual_lookahead_16, tactile_sampling, tactile_guidance, naive_fusion, vital]
image_size: 64
num_demos: 50
rollout_checkpoints: 0
base_steps: 4000
base_args: [--policy.crop_ratio=1.0]
base_batch_size: 32
base_save_freq: 250
world_model_config: configs/world_model/sim.yaml
world_model_ablations: [configs/world_model/sim_tactile_only.yaml, configs/world_model/sim_vision_only.yaml]
world_model_args: [--num_val_episodes=10, --autoencoder.steps=300, --dynamics.steps=600]
verifier_args: [--num_val_episodes=10]
trials_per_goal: 10
eval_jobs: 2
num_candidates: 10
num_threads: 1
bundle_dir: checkpoints/vital_sim
results_dir: benchmarks/results/pipette
