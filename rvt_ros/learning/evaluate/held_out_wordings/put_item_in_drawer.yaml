# Held-out wordings: evaluation only. No training path reads this file (test/test_wordings.py checks it).
# Written by hand with verbs and sentence shapes that neither the task templates nor the generator
# (rvt_ros.policy.wordings) use. `validation` is for tuning; `test` is frozen and never tuned on.
# Each entry: a regular expression over the canonical command, whose named groups fill the wordings.
- pattern: "put the item in the (?P<side>\\w+) drawer"
  validation:
    - "stow the block in the {side} drawer"
    - "tuck the white cube into the {side} drawer"
    - "the item belongs in the {side} drawer, take it there"
  test:
    - "pull out the {side} drawer and drop the cube in it"
    - "hide the block inside the {side} drawer"
    - "file the item away in the {side} drawer"
    - "get the white block into the {side} drawer"
