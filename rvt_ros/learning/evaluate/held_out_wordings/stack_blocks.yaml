# Held-out wordings: evaluation only. No training path reads this file (test/test_wordings.py checks it).
# Written by hand with verbs and sentence shapes that neither the task templates nor the generator
# (rvt_ros.policy.wordings) use. `validation` is for tuning; `test` is frozen and never tuned on.
# Each entry: a regular expression over the canonical command, whose named groups fill the wordings.
- pattern: "stack (?P<n>\\d) (?P<colour>\\w+) blocks"
  validation:
    - "make a tower of {n} {colour} blocks"
    - "take {n} {colour} cubes and heap them one on another"
    - "build a column from {n} of the {colour} blocks"
  test:
    - "i'd like a tower made of {n} {colour} blocks"
    - "assemble {n} {colour} blocks into a single column"
    - "using the {colour} blocks, build a stack {n} high"
    - "arrange {n} {colour} blocks so that each sits on the one below"
