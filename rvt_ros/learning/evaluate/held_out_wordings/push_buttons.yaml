# Held-out wordings: evaluation only. No training path reads this file (test/test_wordings.py checks it).
# Written by hand with verbs and sentence shapes that neither the task templates nor the generator
# (rvt_ros.policy.wordings) use. `validation` is for tuning; `test` is frozen and never tuned on.
# Each entry: a regular expression over the canonical command, whose named groups fill the wordings.
- pattern: "push the (?P<a>\\w+) button"
  validation:
    - "hit the {a} button"
    - "give the {a} button a press"
    - "poke the {a} button"
  test:
    - "depress the {a} button"
    - "the {a} button needs pressing"
    - "activate the {a} button"
    - "click the {a} button"
- pattern: "push the (?P<a>\\w+) button, then the (?P<b>\\w+) button"
  validation:
    - "hit the {a} button first and the {b} button second"
    - "poke the {a} button and after that the {b} button"
    - "the {a} button, then the {b} button: press them"
  test:
    - "start with the {a} button and finish with the {b} button"
    - "click the {a} button followed by the {b} button"
    - "activate the {a} button, after that the {b} button"
    - "first the {a} button, next the {b} button"
- pattern: "push the (?P<a>\\w+) button, then the (?P<b>\\w+) button, then the (?P<c>\\w+) button"
  validation:
    - "hit the {a} button, the {b} button and the {c} button, one after another"
    - "poke {a}, {b} and {c}, in that sequence"
    - "the {a} button, then the {b} button, lastly the {c} button: press them"
  test:
    - "start with the {a} button, go on to the {b} button and finish with the {c} button"
    - "click the {a} button followed by the {b} button and then the {c} button"
    - "activate the buttons {a}, {b}, {c}, in this sequence"
    - "first the {a} button, next the {b} button, last the {c} button"
