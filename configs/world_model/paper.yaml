# The paper's world model (App. B.2-B.3): DINOv3 ViT-B/16 + AnyTouch 2, 384-d projections, 1224-d tokens,
# 6 causal blocks of 16 x 64 heads, MLP 2048, dropout 0.1, history 1 / prediction 1, 224x224 decoders.
# Needs the gated weights (DINOv3 license; xxuan01/AnyTouch2-Model) and a GPU.
dataset_root: data/vital_real
output_dir: outputs/world_model/paper
num_val_episodes: 30
seed: 42
amp: true
model:
  camera_keys: [observation.images.front, observation.images.wrist]
  tactile_key: observation.images.gelsight
  block_size: 8
  image_size: 224
  rgb_encoder: {type: dinov3, pretrained_path: facebook/dinov3-vitb16-pretrain-lvd1689m, image_size: 224,
                hidden_size: 768, num_layers: 12, num_heads: 12, intermediate_size: 3072, patch_size: 16,
                num_register_tokens: 4}
  tactile_encoder: {type: anytouch2, pretrained_path: xxuan01/AnyTouch2-Model, image_size: 224, num_frames: 4,
                    hidden_size: 768, num_layers: 12, num_heads: 12, intermediate_size: 3072, patch_size: 16,
                    projection_dim: 512, tubelet_size: 2, sensor_type: 0, background_subtraction: true}
  dynamics: {proj_dim: 384, action_hidden_dim: 256, action_emb_dim: 64, depth: 6, num_heads: 16, head_dim: 64,
             mlp_dim: 2048, dropout: 0.1, num_hist: 1, num_patches: 196, predict_residual: false}
  rgb_decoder: {channels: 384, num_res_blocks: 4, res_channels: 128, upsample_factors: [4, 4]}
  tactile_decoder: {channels: 384, num_res_blocks: 4, res_channels: 128, upsample_factors: [4, 4]}
cache: {chunk_size: 1024, batch_size: 64}
autoencoder: {steps: 5000, batch_size: 64, lr: 3.0e-4, gradient_weight: 0.0, lpips_weight: 1.0, gan_weight: 0.75,
              disc_start: 600, gen_adv_start: 800, disc_lr: 3.0e-4, disc_ndf: 64, disc_layers: 3}
dynamics: {steps: 100000, batch_size: 16, rollout_horizons: [3, 4, 5], lr_transformer: 5.0e-5,
           lr_action_and_pos: 5.0e-4, lr_proj_and_heads: 5.0e-5, noise_timesteps: 100, noise_p: 0.05,
           max_mask_prob: 0.5}
