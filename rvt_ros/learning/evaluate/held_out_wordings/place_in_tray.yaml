# Held-out wordings: evaluation only. No training path reads this file (test/test_wordings.py checks it).
# Written by hand with verbs and sentence shapes that neither the task templates nor the generator
# (rvt_ros.policy.wordings) use. `validation` is for tuning; `test` is frozen and never tuned on.
# Each entry: a regular expression over the canonical command, whose named groups fill the wordings.
- pattern: "put the (?P<colour>\\w+) block in the tray"
  validation:
    - "toss the {colour} block into the tray"
    - "get the {colour} cube inside the tray"
    - "the {colour} block goes in the tray"
  test:
    - "grab the {colour} block and release it over the tray"
    - "transfer the {colour} cube to the tray"
    - "i want the {colour} block inside the tray"
    - "deposit the {colour} block in the tray"
