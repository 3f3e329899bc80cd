# Held-out wordings: evaluation only. No training path reads this file (test/test_wordings.py checks it).
# Written by hand with verbs and sentence shapes that neither the task templates nor the generator
# (rvt_ros.policy.wordings) use. `validation` is for tuning; `test` is frozen and never tuned on.
# Each entry: a regular expression over the canonical command, whose named groups fill the wordings.
- pattern: "slide the block to the (?P<colour>\\w+) target"
  validation:
    - "shove the block over to the {colour} target"
    - "nudge the cube until it sits on the {colour} target"
    - "get the block onto the {colour} square by pushing it"
  test:
    - "drag the block along the table to the {colour} target"
    - "the block should end up on the {colour} target, keep it on the table"
    - "scoot the block onto the {colour} patch"
    - "move the cube across to the {colour} target without lifting it"
