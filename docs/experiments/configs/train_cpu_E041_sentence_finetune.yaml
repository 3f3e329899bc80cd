# E041: the shipped model fine-tuned once more with the pooled sentence embedding as an extra token,
# as E040's rule asks: the shipped model's own recipe (E033: 1000 steps, wording families with half
# the samples keeping the bags' words, lr 5e-4), from the shipped weights, only the text encoder changed.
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
lr: 0.0005
steps: 1000
warmup_steps: 50
final_lr: 0.0
weight_decay: 1.0e-06
betas:
- 0.9
- 0.999
lamb_clamp_value: 10.0
grad_clip_norm: null
precision: fp32
loss_weights:
  translation: 1.0
  rotation: 1.0
  gripper: 1.0
  collision: 1.0
heatmap_sigma_px: 1.5
augmentation:
  translation_m: 0.125
  yaw_deg: 45.0
  margin_m: 0.0
  max_tries: 10
  follow_held_yaw: false
cameras: null
workspace_center:
- 0.55
- 0.0
- 0.185
workspace_size_m: 0.65
splat_radius_px: 1
max_steps: 25
text_encoder:
  name: minilm
  sentence_token: true
wordings:
  mode: generated
  canonical_p: 0.5
  synonym_p: 0.5
  frame_p: 0.3
  order_p: 0.3
  surface_p: 0.3
wordings_file: null
heldout_fraction: 0.1
first_decision_share: 0.3
task_weights: {}
init_from: checkpoints/rvt_suite_cpu
seed: 0
log_every: 10
eval_every: 500
eval_samples: 64
checkpoint_every: 250
