"""Executor: sequences phases, streams arm segments jerk-limited, commands the hand, reports its phase."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from h2a_drake.execution.plan import ExecutionPlan, PlanSegment
from h2a_drake.systems.executor import Executor, ExecutorParams


def _plan(q0, q1):
    approach = ExecutionPlan.from_samples("approach", np.array([0.0, 1.0, 2.0]), np.array([q0, 0.5 * (q0 + q1), q1]))
    return ExecutionPlan([
        approach,
        PlanSegment("close_hand", "hand", 0.5, width=0.02),
        ExecutionPlan.from_samples("retreat", np.array([0.0, 1.5]), np.array([q1, q0])),
        PlanSegment("release", "hand", 0.3, width=0.08),
    ])


def test_executor_follows_the_plan_and_sequences_phases():
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    q1 = q0 + np.array([0.4, 0.2, -0.1, 0.3, 0.2, -0.2, 0.5])
    dut = Executor(ExecutorParams())
    ctx = dut.CreateDefaultContext()
    dut.GetInputPort("plan").FixValue(ctx, _plan(q0, q1))
    dut.GetInputPort("arm.state_estimated").FixValue(ctx, np.concatenate([q0, np.zeros(7)]))
    sim = Simulator(dut, ctx)
    ctx = sim.get_context()
    log_t, log_q, log_w, phases = [], [], [], []
    sim.Initialize()
    for t in np.arange(0.0, 5.5, 0.01):
        sim.AdvanceTo(t)
        log_t.append(t)
        log_q.append(dut.GetOutputPort("arm.position").Eval(ctx).copy())
        log_w.append(dut.GetOutputPort("hand.command").Eval(ctx)[0])
        phases.append(dut.GetOutputPort("status").Eval(ctx).phase)
    log_q = np.array(log_q)
    np.testing.assert_allclose(log_q[0], q0, atol=1e-3)  # one jerk-limited period in
    # Reached q1 around t = 2-2.5 s, back to q0 at the end.
    i_mid = int(np.argmin(np.linalg.norm(log_q - q1, axis=1)))
    assert np.linalg.norm(log_q[i_mid] - q1) < 5e-3 and 1.8 < log_t[i_mid] < 2.8
    np.testing.assert_allclose(log_q[-1], q0, atol=5e-3)
    # Phases in order; the hand closes during close_hand and opens at release.
    order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert order == ["approach", "close_hand", "retreat", "release", "done"]
    assert min(log_w) == pytest.approx(0.02) and log_w[-1] == pytest.approx(0.08)
    # Jerk-limited: acceleration of the command stays bounded (no steps in velocity).
    acc = np.diff(log_q, 2, axis=0) / 0.01**2
    assert np.max(np.abs(acc)) < 10.0


def test_executor_holds_measured_position_without_a_plan():
    q = np.linspace(-0.3, 0.3, 7)
    dut = Executor()
    ctx = dut.CreateDefaultContext()
    dut.GetInputPort("plan").FixValue(ctx, ExecutionPlan([]))
    dut.GetInputPort("arm.state_estimated").FixValue(ctx, np.concatenate([q, np.zeros(7)]))
    sim = Simulator(dut, ctx)
    ctx = sim.get_context()
    sim.AdvanceTo(0.5)
    np.testing.assert_allclose(dut.GetOutputPort("arm.position").Eval(ctx), q, atol=1e-12)
    assert dut.GetOutputPort("status").Eval(ctx).phase == "idle"
    assert dut.GetOutputPort("hand.command").Eval(ctx)[0] == pytest.approx(0.08)


def test_plan_segment_validation():
    with pytest.raises(ValueError):
        PlanSegment("x", "arm", 1.0)
    with pytest.raises(ValueError):
        PlanSegment("x", "hand", 1.0)
    with pytest.raises(ValueError):
        PlanSegment("x", "fly", 1.0)


def test_hand_command_ramps_over_the_hand_segment():
    """A step in the width command shut the fingers at metres per second: in the 2 ms contact step they passed
    into the mug instead of squeezing it (HangMugTree S1 seed 0, never_grasped). The command moves linearly."""
    q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    plan = ExecutionPlan([
        PlanSegment("close_hand", "hand", 0.8, width=-0.03),
        PlanSegment("wait", "wait", 0.2),
        PlanSegment("open_hand", "hand", 0.0, width=0.08),  # zero length: steps at once
    ])
    dut = Executor(ExecutorParams())
    ctx = dut.CreateDefaultContext()
    dut.GetInputPort("plan").FixValue(ctx, plan)
    dut.GetInputPort("arm.state_estimated").FixValue(ctx, np.concatenate([q0, np.zeros(7)]))
    sim = Simulator(dut, ctx)
    ctx = sim.get_context()
    sim.Initialize()
    widths = []
    for t in np.arange(0.0, 1.1, 0.01):
        sim.AdvanceTo(t)
        widths.append(dut.GetOutputPort("hand.command").Eval(ctx)[0])
    widths = np.array(widths)
    rate = (0.08 + 0.03) / 0.8 * 0.01  # per period
    assert np.max(np.abs(np.diff(widths[:90]))) < rate + 1e-9
    assert widths[40] == pytest.approx(0.08 + 0.5 * (-0.03 - 0.08), abs=2 * rate)
    assert widths[85] == pytest.approx(-0.03)
    assert widths[-1] == pytest.approx(0.08)


def test_executor_settled_on_its_target_with_round_off_motion_keeps_stepping():
    """A settled state with round-off velocity/acceleration (from an evaluation trial) made ruckig raise."""
    q = np.array([-2.865534395287206, -0.9734069112823095, 2.191022201325439, -1.586581210921949,
                  0.8263791580471999, 0.4478681144622566, 2.685668568936087])
    v = np.array([0, 4.935505948818359e-19, 3.132867065681246e-18, -2.168404344971009e-19, 1.084202172485504e-19, 0,
                  8.470329472543003e-22])
    a = np.array([0, 1.110223024625157e-16, -2.220446049250313e-16, 0, 0, 0, 0])
    target = q.copy()
    target[1] = -0.9734069112823094  # one ulp away, as in the trial
    plan = ExecutionPlan([ExecutionPlan.from_samples("hold", np.array([0.0, 1.0]), np.array([target, target]))])
    dut = Executor(ExecutorParams())
    ctx = dut.CreateDefaultContext()
    dut.GetInputPort("plan").FixValue(ctx, plan)
    dut.GetInputPort("arm.state_estimated").FixValue(ctx, np.concatenate([q, np.zeros(7)]))
    # q, v, a, width, segment index, segment start, initialised, width held
    ctx.SetDiscreteState(np.concatenate([q, v, a, [0.08, 0, 0.0, 1.0, 0.08]]))
    sim = Simulator(dut, ctx)
    sim.AdvanceTo(0.05)
    np.testing.assert_allclose(dut.GetOutputPort("arm.position").Eval(sim.get_context()), target, atol=1e-12)
