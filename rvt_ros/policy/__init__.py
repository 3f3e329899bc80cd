"""RVT policy: MVT model (mvt), text encoders (text), proprio (proprio), rotation coding (rotation),
heatmap decoding (decode), losses (losses), checkpoints (checkpoint) and the Agent (agent).

Submodules are imported explicitly (e.g. `from rvt_ros.policy.mvt import MVT`) so that importing one
piece does not pull torch models or transformers into processes that do not need them."""
