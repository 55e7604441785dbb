# Verifiers of every task on the 50 demonstrations alone, as wipe_bundle.yaml trains them for wiping:
# demonstrations, the joint world model (300 autoencoder + 600 dynamics steps) and the visual and tactile
# verifiers, then their preference-order accuracy on 10 held-out episodes with rival goals (GT and Pred).
# Needs no base policy. One task per process keeps both cores busy:
#   lerobot-vital-experiment --config_path=configs/experiment/verifiers_demos.yaml --tasks='[insertion]'
#   lerobot-vital-experiment --config_path=configs/experiment/verifiers_demos.yaml --tasks='[pipette]'
root: outputs/vital_sim
tasks: [wipe, insertion, pipette]
stages: [demos, world_model, verifiers, eval_models]
image_size: 64
num_demos: 50
rollout_checkpoints: 0
world_model_config: configs/world_model/sim.yaml
world_model_ablations: []
world_model_args: [--num_val_episodes=10, --autoencoder.steps=300, --dynamics.steps=600]
verifier_args: [--num_val_episodes=10]
num_threads: 1
results_dir: benchmarks/results
