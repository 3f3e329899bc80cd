"""Limits every layer shares (the policy's step encoding, the dataset, the episode loop, the nodes)."""

#: Keyframes per episode at most: the episode loop's cap, and the proprio step encoding's length
#: unless a checkpoint says otherwise.
MAX_STEPS = 25
