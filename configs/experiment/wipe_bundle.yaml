# The models shipped in checkpoints/vital_sim/wipe, which the README's main job evaluates: wiping only,
# 50 demonstrations, the world model and verifiers on the demonstrations alone (no policy rollouts),
# schedules sized for a 2-core CPU. Regenerate them with
#   lerobot-vital-experiment --config_path=configs/experiment/wipe_bundle.yaml
# and evaluate the trained models (not the bundle) with --stages='[eval,report]'.
# The bundle's visual verifier is the latent progress head of the last three stages: candidate sets
# recorded with the bundle as first written (seeds 300010-300019 for validation, 300020-300049 for
# training), a first head on them, then three rounds of 10 episodes steered by ViTaL with the last head
# (seeds 300050-300059 with the first, 300060-300069 with the second, 300070-300079 with the third; every
# candidate executed and labelled), each followed by a head on the training sets and every steered set so
# far; bundle_latent puts the fourth head in place of the frame verifier the bundle stage wrote.
# Re-recording the candidate sets needs the bundle as the bundle stage wrote it (its frame verifier breaks
# the recorder's ties).
root: outputs/vital_sim_wipe
tasks: [wipe]
stages: [demos, base, world_model, ablations, verifiers, eval_models, bundle, candidates, latent_verifier,
  bundle_latent, tactile_head]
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
steered_candidate_episodes: 10
latent_rounds: 4
# tactile_head: the tactile head the bundle ships, on the demonstrations plus 90 rollouts of the base
# policy (record seed 500000) and 20 of the bundle steered by ViTaL with the fourth latent head (seed
# 510000), where the eraser is pressed far harder than the scripted demonstrations ever press it.
tactile_rollouts: 90
tactile_steered_rollouts: 20
num_threads: 1
bundle_dir: checkpoints/vital_sim
results_dir: benchmarks/results/wipe
