# A diagnostic, not a model to ship: the lower cube's recipe on the two drawer tasks only, with 90 %
# of the draws from first decisions (where only the command says which drawer), for 2000 steps
# (16k samples, about 13 min here). Does the cpu preset learn "left / middle / right" when that is
# almost all it trains on? At step 2000 it did not, on held-out open_drawer scenes; resumed to
# step 4000-6000 it did, "middle" best and "left" least (docs/experiments/E005).
#   rvt-ros train --data /tmp/rvt_data/bags/open_drawer_* /tmp/rvt_data/bags/put_item_in_drawer_* \
#       --config configs/train_cpu_drawer_first_decisions.yaml --out /tmp/rvt_data/drawer_first --cache-dir /tmp/rvt_data/cache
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
augmentation: {follow_held_yaw: false}
