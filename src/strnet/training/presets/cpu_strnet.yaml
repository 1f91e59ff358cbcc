# CPU training recipe for STRNet on simulator data (strnet train -c cpu_strnet.yaml).
#
# Data (17 minutes with 2 workers on a 2-core machine): .venv/bin/strnet sim generate --out data
# --scenes 3000 --seed-start 100000 --min-length 3 --max-length 12 --image-size 32 32 --test-fraction 0.05
# --split-excursions --workers 2 (writes data/strnet_sim and data/splits/strnet_sim; set
# metric_waypoint_spacing below to the value it prints if it differs, and warmup_epochs=0.025 for data
# this large). Where this departs from the reference recipe (strnetnew.yaml), and why, is in
# docs/design.md, "CPU training recipe".
project_name: strnet-cpu
run_name: cpu-strnet
model_type: strnetnew
seed: 0
use_wandb: false
context_size: 3
len_traj_pred: 8
image_size: [32, 32]
# The light trunk with BatchNorm: per-image GroupNorm hides how much the current and goal images
# differ, and EfficientNet-B0 costs ~5x more per step on a CPU. Its last map is pooled to a 2 x 2 grid,
# not to one vector: global pooling loses on which side the open floor lies (30 minutes of STRNet from
# scratch: 22 % / 30 % basic success against 8 % / 24 % with global pooling, `convnet-small`).
obs_encoder: convnet-small-2x2
trunk_norm: batch
# One spatio-temporal block: with the reference's two, the distance head did not fit even 64 fixed
# samples in 150 steps; with one it fell to 2% of the label variance in 300.
gnn_layers: 1
K_list: [8]
batch_size: 16
epochs: 1000            # the time budget ends the run
max_minutes: 60
lr: 3.0e-4              # 1e-3 kept the distance ranking near 0; 3e-4 reached a test rank correlation of 0.4
optimizer: adamw
scheduler: cosine
# The cosine spans the training minutes (max_minutes), not epochs: a run bounded by time otherwise
# ends with the lr still at its peak.
schedule_over: minutes
warmup: true
warmup_epochs: 0.1
ema_power: 0.5
# The reference's 1e-4 leaves the encoder no distance signal; at 0.1 the distance term (~1.3) dwarfs the
# noise term (~0.01) and the shared encoder learns distance alone (64 fixed samples: end-point R^2 after
# 500 steps 0.64 at 0.1, 0.89 at 1e-3; the 60-minute runs behind this recipe used 0.01).
alpha: 0.01
goal_mask_prob: 0.25
# Four (timestep, noise) draws per sample share one encoder pass (a step costs ~1.4x): on 64 fixed
# samples the end-point R^2 after 300 steps was 0.78 with 8 draws and 0.12 with 1.
noise_draws: 4
flip_prob: 0.5          # mirror half the samples left-right (images, lateral labels, sin(yaw))
# A direct regression of the clean action from the condition, by a training-only head: the denoiser
# alone gave the condition a weak goal-to-action signal; with it the policies reached their first
# closed-loop goals.
aux_action_weight: 1.0
# The range the diffusion head normalises action deltas (in units of metric_waypoint_spacing) into
# [-1, 1]. The reference's [-2.5, -4]..[5, 4] suits real robots; the simulator's deltas lie in
# [-0.1, 1.1] forward and [-1.1, 1.1] sideways (max_v / frame_rate bounds them), so with it they filled
# 2-14 % of the range and the denoiser's signal drowned in its unit noise. With this range, 64 fixed
# samples were fitted to an end-point R^2 of 0.64 in 500 steps; with the reference's, -0.94 after 300.
action_stats: {min: [-0.2, -1.2], max: [1.2, 1.2]}
distance_bias_init: auto
num_workers: 0
distance: {min_dist_cat: 0, max_dist_cat: 20}
action: {min_dist_cat: 3, max_dist_cat: 20}
print_log_freq: 50
image_log_freq: 0
eval_freq: 1000         # validate at the end of the budget
datasets:
  strnet_sim:
    data_folder: data/strnet_sim
    train: data/splits/strnet_sim/train
    test: data/splits/strnet_sim/test
    end_slack: 0
    goals_per_obs: 1
    negative_mining: true
    metric_waypoint_spacing: 0.103
