# Held-out wordings: evaluation only. No training path reads this file (test/test_wordings.py checks it).
# Written by hand with verbs and sentence shapes that neither the task templates nor the generator
# (rvt_ros.policy.wordings) use. `validation` is for tuning; `test` is frozen and never tuned on.
# Each entry: a regular expression over the canonical command, whose named groups fill the wordings.
- pattern: "turn the (?P<side>\\w+) tap (?P<direction>\\w+)"
  validation:
    - "spin the {side} tap {direction}"
    - "crank the {side} tap's handle {direction}"
    - "give the {side} tap a {direction} quarter turn"
  test:
    - "wind the {side} tap {direction}"
    - "the {side} tap should be turned {direction}"
    - "grab the {side} tap's handle and swing it {direction}"
    - "twirl the {side} tap {direction}"
