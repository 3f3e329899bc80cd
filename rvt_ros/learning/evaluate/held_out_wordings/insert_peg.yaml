# Held-out wordings: evaluation only. No training path reads this file (test/test_wordings.py checks it).
# Written by hand with verbs and sentence shapes that neither the task templates nor the generator
# (rvt_ros.policy.wordings) use. `validation` is for tuning; `test` is frozen and never tuned on.
# Each entry: a regular expression over the canonical command, whose named groups fill the wordings.
- pattern: "put the peg in the (?P<colour>\\w+) hole"
  validation:
    - "stick the peg into the {colour} hole"
    - "plug the peg into the {colour} block"
    - "drop the peg into the {colour} hole"
  test:
    - "seat the peg in the hole of the {colour} block"
    - "the peg goes into the {colour} hole"
    - "lower the white peg into the {colour} hole"
    - "grab the peg and plug it into the {colour} square hole"
