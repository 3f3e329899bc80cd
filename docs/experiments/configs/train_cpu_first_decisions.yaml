# configs/train_cpu_low_cube.yaml (the first model's first sitting with the cube 13 cm lower) with 30 %
# of each task's draws taken from the episodes' first decisions (step 0), about 3x their uniform
# share. The first keyframe is the one decision only the command can settle (which drawer, which
# colour). The low-cube model took this share from step 19000 on, and its first decisions then
# followed colour words but not drawer words (docs/experiments/E009). Not run from the start yet:
# compare its step 7000 with the lower cube's (14.5 %) and check benchmarks/language_probe.py's
# step-0 shift.
preset: cpu
lr: 0.003
warmup_steps: 300
steps: 8000
eval_every: 1000
checkpoint_every: 1000
seed: 0
workspace_center: [0.55, 0.0, 0.185]
first_decision_share: 0.3
# follow_held_yaw false: every label yaw-canonicalized, the rule this recipe's runs used
# (docs/experiments/E008).
augmentation: {follow_held_yaw: false}
