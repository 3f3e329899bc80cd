# A diagnostic, not a model to ship: configs/train_cpu_drawer_first_decisions.yaml without the yaw
# augmentation (translation stays). The scene's cabinet turns by at most 15 degrees; the yaw
# augmentation adds up to 45 more, so "left" must be read against the cabinet's own frame. Do
# the drawer words get learned sooner without it? Yes: 83 % of held-out first decisions at the
# asked handle at step 2000, against 40 % (docs/experiments/E007):
#   rvt-ros train --data /tmp/rvt_data/bags/open_drawer_* /tmp/rvt_data/bags/put_item_in_drawer_* \
#       --config configs/train_cpu_drawer_no_yaw.yaml --out /tmp/rvt_data/drawer_no_yaw --cache-dir /tmp/rvt_data/cache
#   rvt-ros train --data ... --out /tmp/rvt_data/drawer_no_yaw --cache-dir /tmp/rvt_data/cache --resume --steps 4000  # (stopped early here)
preset: cpu
lr: 0.003
warmup_steps: 300
steps: 2000
eval_every: 500
checkpoint_every: 1000
seed: 0
workspace_center: [0.55, 0.0, 0.185]
first_decision_share: 0.9
# follow_held_yaw false: every label yaw-canonicalized, the rule this recipe's runs used
# (docs/experiments/E008).
augmentation: {yaw_deg: 0.0, follow_held_yaw: false}
