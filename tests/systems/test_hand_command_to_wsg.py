"""HandCommandToWsg: hand.command (m, negative = squeeze) -> the WSG command's signed width and grasp force."""

import numpy as np
import pytest

from h2a_drake.hardware.messages import HandCommandToWsg, HandForceParams


@pytest.mark.parametrize("width,position,force", [
    (0.08, 0.08, 40.0),  # open
    (0.03, 0.03, 40.0),  # a width: move/grasp with the move force
    (0.0, 0.0, 40.0),
    (-0.01, -0.01, 40.0),  # a light squeeze: 2000 N/m * 0.01 m = 20 N, at least the move force
    (-0.03, -0.03, 60.0),  # the privileged grasps' squeeze
    (-0.04, -0.04, 70.0),  # capped at the hand's 70 N
    (-0.2, -0.04, 70.0),  # beyond the contract: clipped
    (0.5, 0.08, 40.0),
    (np.nan, 0.08, 40.0),  # non-finite: open, never NaN on the wire
])
def test_mapping(width, position, force):
    dut = HandCommandToWsg(HandForceParams(move_force_n=40.0, squeeze_force_n_per_m=2000.0, max_force_n=70.0))
    ctx = dut.CreateDefaultContext()
    dut.GetInputPort("hand.command").FixValue(ctx, [width])
    assert dut.GetOutputPort("position").Eval(ctx)[0] == pytest.approx(position)
    assert dut.GetOutputPort("force_limit").Eval(ctx)[0] == pytest.approx(force)
