"""HandHold: passes hand.command through until the arm watchdog faults, then freezes the last one."""

import pytest
from pydrake.systems.analysis import Simulator

from h2a_drake.hardware.safety import HandHold


def test_passes_through_then_freezes_on_a_fault():
    dut = HandHold(0.002, initial_width=0.08)
    sim = Simulator(dut)
    ctx = sim.get_mutable_context()
    dut.GetInputPort("fault").FixValue(ctx, [0.0])
    dut.GetInputPort("hand.command").FixValue(ctx, [-0.03])  # squeezing a held cup
    sim.AdvanceTo(0.01)
    assert dut.GetOutputPort("hand.command").Eval(ctx)[0] == pytest.approx(-0.03)
    dut.GetInputPort("fault").FixValue(ctx, [1.0])  # stale status
    sim.AdvanceTo(0.02)
    dut.GetInputPort("hand.command").FixValue(ctx, [0.08])  # the plan would release it now
    dut.GetInputPort("fault").FixValue(ctx, [0.0])  # (the watchdog's fault is latched; this one too)
    sim.AdvanceTo(0.05)
    assert dut.GetOutputPort("hand.command").Eval(ctx)[0] == pytest.approx(-0.03)
