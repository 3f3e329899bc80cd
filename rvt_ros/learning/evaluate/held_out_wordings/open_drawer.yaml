# Held-out wordings: evaluation only. No training path reads this file (test/test_wordings.py checks it).
# Written by hand with verbs and sentence shapes that neither the task templates nor the generator
# (rvt_ros.policy.wordings) use. `validation` is for tuning; `test` is frozen and never tuned on.
# Each entry: a regular expression over the canonical command, whose named groups fill the wordings.
- pattern: "open the (?P<side>\\w+) drawer"
  validation:
    - "pull out the {side} drawer"
    - "get the {side} drawer open"
    - "tug on the {side} drawer's handle until it opens"
  test:
    - "i need the {side} drawer opened"
    - "yank the {side} drawer toward you"
    - "draw the {side} drawer out"
    - "make the {side} drawer come out of the cabinet"
