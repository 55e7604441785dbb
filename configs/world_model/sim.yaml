# Simulated benchmark (64x64 images, trainable encoders, small dynamics): CPU-trainable.
# lerobot-vital-train-world-model --config_path configs/world_model/sim.yaml --dataset_root <root>
dataset_root: data/vital_sim
output_dir: outputs/world_model/sim
num_val_episodes: 30
seed: 42
model:
  camera_keys: [observation.images.front, observation.images.wrist]
  tactile_key: observation.images.gelsight
  block_size: 8
  image_size: 64
  rgb_encoder: {type: trainable, image_size: 64, channels: 64, num_downsamples: 3, num_res_blocks: 1, embed_dim: 64}
  tactile_encoder: {type: trainable, image_size: 64, channels: 64, num_downsamples: 3, num_res_blocks: 1, embed_dim: 64}
  dynamics: {proj_dim: 128, action_hidden_dim: 128, action_emb_dim: 64, depth: 4, num_heads: 4, head_dim: 32,
             mlp_dim: 512, dropout: 0.1, num_hist: 1, predict_residual: true}
  rgb_decoder: {channels: 128, num_res_blocks: 2, res_channels: 64, upsample_factors: [2, 2, 2]}
  tactile_decoder: {channels: 128, num_res_blocks: 2, res_channels: 64, upsample_factors: [2, 2, 2]}
cache: {chunk_size: 2048, batch_size: 128}
# Checkpoints every 100 steps: a CPU step takes seconds, and an interrupted run resumes from the last one.
autoencoder: {steps: 3000, batch_size: 32, lr: 3.0e-4, gradient_weight: 1.0, foreground_weight: 10.0, lpips_weight: 0.0,
              gan_weight: 0.0, save_every: 100}
# Larger learning rates than the paper's (5e-5 / 5e-4 / 5e-5): a few thousand CPU steps instead of 100k.
dynamics: {steps: 4000, batch_size: 16, rollout_horizons: [3, 4, 5], lr_transformer: 3.0e-4,
           lr_action_and_pos: 1.0e-3, lr_proj_and_heads: 3.0e-4, save_every: 100, val_every: 1000}
