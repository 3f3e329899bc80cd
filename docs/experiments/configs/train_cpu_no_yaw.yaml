# The low-cube model's first sitting (configs/train_cpu_low_cube.yaml: cpu preset, lr 3e-3, 300
# warm-up steps, an 8000-step cosine, seed 0, the lower cube) without the yaw augmentation (the
# +-12.5 cm translation stays). On the two drawer tasks, dropping it let the model read "left /
# middle / right" on new scenes by step 2000 (83 % of first decisions at the asked handle,
# against 40 % with it). The scenes already turn
# their objects; the model underfits, so an augmentation that makes fitting harder may cost more
# than it gives. Its step 7000: 15 % (30 of 200), the low-cube run's step 7000: 14.5 % (29); after
# the second sitting (--resume --steps 16000, stopped after 14000) 27 % (54) against 24.5 % (49),
# within the spread; at step 28000 (the low-cube run's third and fourth sittings) 32 % (64) against
# 35 % (70), drawers still unread. No gain: the default keeps the yaw (docs/experiments/E007).
#   rvt-ros train --data /tmp/rvt_data/bags --config configs/train_cpu_no_yaw.yaml --out /tmp/rvt_data/no_yaw \
#       --cache-dir /tmp/rvt_data/cache
preset: cpu
lr: 0.003
warmup_steps: 300
steps: 8000
eval_every: 1000
checkpoint_every: 1000
seed: 0
workspace_center: [0.55, 0.0, 0.185]
# follow_held_yaw false: every label yaw-canonicalized, the rule this recipe's runs used
# (docs/experiments/E008).
augmentation: {yaw_deg: 0.0, follow_held_yaw: false}
