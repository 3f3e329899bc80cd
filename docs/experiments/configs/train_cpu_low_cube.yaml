# The first model's first sitting (checkpoints/archive/rvt_suite_cpu_table_cube; cpu preset,
# lr 3e-3, 300 warm-up steps, an 8000-step cosine, seed 0) with the workspace cube 13 cm lower:
# z from -0.14 to 0.51 m instead of -0.01 to 0.64 m. With the default cube, the +-12.5 cm z
# augmentation moves the table top out of the cube in 38 % of the samples; here it stays inside
# in all of them, and every augmented target (z <= 0.30 + 0.125 m) is still below the top face.
# Compare its step 7000 with that run's step 7000 (10.5 %; docs/experiments/E001).
# The low-cube model (checkpoints/archive/rvt_suite_cpu_low_cube) is this run continued to step 38000
# (docs/experiments/E009).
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
augmentation: {follow_held_yaw: false}
