# Same keys and values as the reference NoMaD training config (train/config/nomad.yaml).
project_name: nomad
run_name: nomad
use_wandb: True
train: True
batch_size: 256
epochs: 100
gpu_ids: [0]
num_workers: 12
lr: 1e-4
optimizer: adamw
clipping: False
max_norm: 1.
scheduler: "cosine"
warmup: True
warmup_epochs: 4
cyclic_period: 10
plateau_patience: 3
plateau_factor: 0.5
seed: 0
model_type: nomad
vision_encoder: nomad_vint
encoding_size: 256
obs_encoder: efficientnet-b0
attn_unet: False
cond_predict_scale: False
mha_num_attention_heads: 4
mha_num_attention_layers: 4
mha_ff_dim_factor: 4
down_dims: [64, 128, 256]
num_diffusion_iters: 10
normalize: True
context_type: temporal
context_size: 3
alpha: 1e-4
distance:
  min_dist_cat: 0
  max_dist_cat: 20
action:
  min_dist_cat: 3
  max_dist_cat: 20
len_traj_pred: 8
learn_angle: False
image_size: [96, 96]
datasets:
  recon:
    data_folder: ./datasets/recon
    train: ./datasets/data_splits/recon/train
    test: ./datasets/data_splits/recon/test
    end_slack: 3
    goals_per_obs: 1
    negative_mining: True
print_log_freq: 100
image_log_freq: 1000
num_images_log: 8
pairwise_test_freq: 0
eval_fraction: 0.25
wandb_log_freq: 10
eval_freq: 1
goal_mask_prob: 0.5
