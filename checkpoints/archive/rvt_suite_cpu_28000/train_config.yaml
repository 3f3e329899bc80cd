# The wide run (configs/train_cpu_wide.yaml) at step 28000 of its 40000-step schedule; steps 0-19000 ran with
# first_decision_share 0 (the config's), steps 19000-28000 with 0.3 (--first-decision-share 0.3). README, "The shipped model".
preset: cpu
model:
  attention_dim: 256
  attention_heads: 4
  image_channels: 32
  proprio_channels: 32
  decoder_channels: 32
  head_hidden:
  - 128
  - 64
batch_size: 8
lr: 0.003
steps: 40000
warmup_steps: 300
final_lr: 0.0
weight_decay: 1.0e-06
betas:
- 0.9
- 0.999
lamb_clamp_value: 10.0
grad_clip_norm: null
precision: bf16
loss_weights: {}
heatmap_sigma_px: 1.5
augmentation:
  follow_held_yaw: false
cameras: null
workspace_center:
- 0.55
- 0.0
- 0.185
workspace_size_m: 0.65
splat_radius_px: 1
max_steps: 25
text_encoder: minilm
heldout_fraction: 0.1
first_decision_share: 0.3
seed: 0
log_every: 10
eval_every: 1000
eval_samples: 64
checkpoint_every: 1000
