# The recipe of the shipped model's first run (checkpoints/rvt_suite_cpu/README.md): the cpu preset
# made wider (attention 256 in 4 heads of 64; 32-channel image, proprio and decoder features; 4.8 M
# parameters), the workspace cube lowered to z 0.185 m so that its floor stays below the table under
# the augmentation's shifts, LAMB at lr 3e-3 with 300 warm-up steps and a fixed 40000-step cosine
# schedule, so a stopped run continues with --resume alone.
preset: cpu
model:
  attention_dim: 256
  attention_heads: 4
  image_channels: 32
  proprio_channels: 32
  decoder_channels: 32
  head_hidden: [128, 64]
lr: 0.003
warmup_steps: 300
steps: 40000
eval_every: 1000
checkpoint_every: 1000
seed: 0
workspace_center: [0.55, 0.0, 0.185]
# follow_held_yaw false: every label yaw-canonicalized, the rule this recipe's runs used
# (docs/experiments/E008).
augmentation: {follow_held_yaw: false}
