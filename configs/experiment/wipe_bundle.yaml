# The models shipped in checkpoints/vital_sim/wipe, which the README's main job evaluates: wiping only,
# 50 demonstrations, the world model and verifiers on the demonstrations alone (no policy rollouts),
# schedules sized for a 2-core CPU. Regenerate them with
#   lerobot-vital-experiment --config_path=configs/experiment/wipe_bundle.yaml
# and evaluate the trained models (not the bundle) with --stages='[eval,report]'. The README's latent
# progress verifier for the bundle (candidate sets of seeds 300010-300019 for validation and 300020-300049
# for training, recorded with the bundle, then the head):
#   lerobot-vital-experiment --config_path=configs/experiment/wipe_bundle.yaml --stages='[candidates,latent_verifier]'
# and ViTaL with it: --stages='[eval,report]' --use_bundle=true --eval_verifier=latent --eval_name=eval_latent
# A second round on the states ViTaL reaches with that head (10 steered episodes, seeds 300050-300059,
# every candidate executed and labelled, then a second head on the training and steered sets):
#   ... --stages='[candidates,latent_verifier]' --steered_candidate_episodes=10
root: outputs/vital_sim_wipe
tasks: [wipe]
stages: [demos, base, world_model, ablations, verifiers, eval_models, bundle]
methods: [base, visual_lookahead_16, tactile_guidance, naive_fusion, vital]
image_size: 64
num_demos: 50
rollout_checkpoints: 0
# The shipped base policy ran this schedule with base_steps 3000, then the same command resumed it with
# --base_steps=6000 and again with --base_steps=12000 (each resume restarts the cosine schedule, at half
# the learning rate); from scratch, 12000 steps run one cosine schedule.
base_steps: 12000
base_batch_size: 32
base_save_freq: 250
world_model_config: configs/world_model/sim.yaml
world_model_ablations: [configs/world_model/sim_tactile_only.yaml]
world_model_args: [--num_val_episodes=10, --autoencoder.steps=300, --dynamics.steps=600]
verifier_args: [--num_val_episodes=10]
trials_per_goal: 10
eval_jobs: 2
num_candidates: 10
num_threads: 1
bundle_dir: checkpoints/vital_sim
results_dir: benchmarks/results/wipe
