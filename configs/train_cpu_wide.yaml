# The low-cube model's recipe (configs/train_cpu_low_cube.yaml: cpu preset, lr 3e-3, 300 warm-up steps,
# seed 0, the lower cube) made wider: attention 256 in 4 heads of 64, 32-channel image, proprio and
# decoder features. 4.8 M parameters; on 2 cores 8 training samples/s in `rvt-ros bench train --config`
# (synthetic clouds), a median 8.9 on the suite's bags (its first 7000 steps). The 40000-step schedule
# is fixed, so a run continues with --resume alone (add --first-decision-share 0.3 from step 19000 on,
# as the low-cube run did).
# Its steps 7000, 14000 and 28000: 18 %, 25 % and 66 % of 200 episodes (the low-cube run's: 14.5 %,
# 24.5 % and 35 %). Step 28000 is the shipped model (README, "The shipped model").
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
# (docs/experiments.md, "Held turns keep their direction").
augmentation: {follow_held_yaw: false}
