# E040 arm sentence_wordings: MiniLM tokens + the pooled sentence embedding as one more token, wording families (E033's mix).
# 400 steps at E033's learning rate from the shipped model's parent (the first fine-tune, canonical
# commands only), put in runs/parent first:
#   mkdir -p runs/parent && git archive 7ba34c2 checkpoints/rvt_suite_cpu | tar -x --strip-components=2 -C runs/parent
# The four arms differ only in the text encoder and the wordings mode.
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
steps: 400
warmup_steps: 20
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
init_from: runs/parent
seed: 0
log_every: 10
eval_every: 400
eval_samples: 64
checkpoint_every: 100
