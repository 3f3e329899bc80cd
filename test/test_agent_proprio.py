import numpy as np
import pytest

from rvt_ros.policy.proprio import PROPRIO_DIM, ProprioSpec, make_proprio, step_feature


def test_proprio_definition():
    p = make_proprio(True, [0.04, 0.039], step=0, max_steps=25)
    assert p.dtype == np.float32 and p.shape == (PROPRIO_DIM,)
    np.testing.assert_allclose(p, [1.0, 0.04, 0.039, 1.0], atol=1e-7)
    assert make_proprio(False, [0, 0], 24, 25)[0] == 0.0
    assert step_feature(24, 25) == -1.0
    assert step_feature(12, 25) == 0.0
    with pytest.raises(ValueError):
        make_proprio(True, [0.04], 0, 25)
    with pytest.raises(ValueError):
        make_proprio(True, [0.04, float("nan")], 0, 25)


def test_proprio_spec_round_trip():
    spec = ProprioSpec(max_steps=10)
    assert ProprioSpec.from_config(spec.to_config()) == spec
    np.testing.assert_allclose(spec.build(True, [0.01, 0.01], 9), [1, 0.01, 0.01, -1], atol=1e-7)
    with pytest.raises(ValueError):
        ProprioSpec.from_config({"max_steps": 10, "fields": ["gripper_open"]})
