# A diagnostic, not a model to ship: configs/train_cpu_drawer_first_decisions.yaml with the text
# encoder's embedding layer (layer 0) concatenated to its last layer, 768-d tokens. MiniLM's last
# layer puts "left" and "right" close together (token cosine 0.79; 0.50 at layer 0), and models
# trained on it told "middle" from "a side" but not left from right (docs/experiments/E005)
#. Does a wider gap between the words help? No: 33 % at every step
# to 6000, 0 mm shift (docs/experiments/E007). Run like the original:
#   rvt-ros train --data /tmp/rvt_data/bags/open_drawer_* /tmp/rvt_data/bags/put_item_in_drawer_* \
#       --config configs/train_cpu_drawer_words.yaml --out /tmp/rvt_data/drawer_words --cache-dir /tmp/rvt_data/cache
#   rvt-ros train --data ... --out /tmp/rvt_data/drawer_words --cache-dir /tmp/rvt_data/cache --resume --steps 6000
preset: cpu
lr: 0.003
warmup_steps: 300
steps: 2000
eval_every: 500
checkpoint_every: 1000
seed: 0
workspace_center: [0.55, 0.0, 0.185]
first_decision_share: 0.9
text_encoder: {name: minilm, layers: [0, 6]}
# follow_held_yaw false: every label yaw-canonicalized, the rule this recipe's runs used
# (docs/experiments/E008).
augmentation: {follow_held_yaw: false}
