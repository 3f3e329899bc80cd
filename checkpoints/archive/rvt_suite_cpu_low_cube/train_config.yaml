preset: cpu
model: {}
batch_size: 8
lr: 0.003
steps: 38000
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
augmentation: {follow_held_yaw: false}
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
