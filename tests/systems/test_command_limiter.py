"""CommandLimiter: no command before a measured position; then joint position limits, joint velocity limits
and the TCP workspace box, applied each period before anything is sent."""

import dataclasses as dc

import numpy as np
import pytest
from drake import lcmt_panda_status
from pydrake.systems.analysis import Simulator

from h2a_drake.config import Hardware, Scenario
from h2a_drake.hardware.safety import ArmLimits, CommandLimiter

PERIOD = 0.002
Q0 = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


@pytest.fixture(scope="module")
def limits():
    return ArmLimits.from_scenario(Scenario(), Hardware())


def _status(q):
    msg = lcmt_panda_status()
    msg.utime = 1
    msg.num_joints = 7
    msg.joint_position = list(map(float, q))
    msg.joint_position_desired = list(map(float, q))
    return msg


def _limiter(limits, q_meas=Q0):
    dut = CommandLimiter(limits, PERIOD)
    sim = Simulator(dut)
    ctx = sim.get_mutable_context()
    dut.GetInputPort("panda_status").FixValue(ctx, _status(q_meas) if q_meas is not None else lcmt_panda_status())
    return dut, sim, ctx


def test_limits_are_the_urdf_ones(limits):
    np.testing.assert_allclose(limits.q_upper[:2], [2.8973 - 0.02, 1.7628 - 0.02])
    np.testing.assert_allclose(limits.q_lower[5], -0.0175 + 0.02)
    np.testing.assert_allclose(limits.v_max, [2.175] * 4 + [2.61] * 3)
    assert limits.outside_distance(Q0) == 0.0  # the ready pose is inside the default box


def test_nothing_is_commanded_before_a_status(limits):
    dut, sim, ctx = _limiter(limits, q_meas=None)
    dut.GetInputPort("position").FixValue(ctx, Q0)
    assert dut.GetOutputPort("ready").Eval(ctx)[0] == 0.0
    with pytest.raises(RuntimeError, match="no lcmt_panda_status"):
        dut.GetOutputPort("position").Eval(ctx)
    sim.AdvanceTo(0.02)
    assert not dut.GetOutputPort("status").Eval(ctx).ready


def test_first_command_is_the_measured_position_then_velocity_limited(limits):
    q_meas = Q0 + 0.05
    dut, sim, ctx = _limiter(limits, q_meas)
    target = q_meas.copy()
    target[0] += 0.5  # far: needs 0.5 / (2.175 * 0.002) = 115 periods
    dut.GetInputPort("position").FixValue(ctx, target)
    assert dut.GetOutputPort("ready").Eval(ctx)[0] == 1.0
    np.testing.assert_array_equal(dut.GetOutputPort("position").Eval(ctx), q_meas)  # before any update
    log = []
    for k in range(1, 140):
        sim.AdvanceTo(k * PERIOD)
        log.append(dut.GetOutputPort("position").Eval(ctx).copy())
    log = np.array(log)
    steps = np.abs(np.diff(log[:, 0]))
    assert steps.max() <= 2.175 * PERIOD + 1e-12
    np.testing.assert_allclose(log[:100, 0] - q_meas[0], 2.175 * PERIOD * np.arange(1, 101), atol=1e-9)
    np.testing.assert_allclose(log[-1], target, atol=1e-12)
    counts = dut.GetOutputPort("status").Eval(ctx).counts
    assert 110 <= counts["velocity_clipped"] <= 116 and counts["position_clipped"] == 0


def test_requests_beyond_joint_limits_stop_at_the_margin():
    no_box = dc.replace(Hardware(), workspace_min=[-10.0] * 3, workspace_max=[10.0] * 3)
    dut, sim, ctx = _limiter(ArmLimits.from_scenario(Scenario(), no_box))
    target = Q0.copy()
    target[3] = 0.5  # joint 4's upper limit is -0.0698
    dut.GetInputPort("position").FixValue(ctx, target)
    sim.AdvanceTo(2.0)
    q = dut.GetOutputPort("position").Eval(ctx)
    assert q[3] == pytest.approx(-0.0698 - 0.02)
    assert dut.GetOutputPort("status").Eval(ctx).position_clipped


# From the ready pose (TCP 0.487 m above the table) this reaches forward and down to 0.397 m.
REACH_DOWN = Q0 + np.array([0.0, 0.6, 0.0, 0.3, 0.0, 0.0, 0.0])
REACH_UP = Q0 + np.array([0.0, -0.5, 0.0, 0.0, 0.0, 0.0, 0.0])  # back and up to 0.615 m


def test_workspace_box_blocks_the_tcp_leaving():
    lim = ArmLimits.from_scenario(Scenario(), dc.replace(Hardware(), workspace_min=[0.15, -0.6, 0.45]))
    assert lim.tcp_position(Q0)[2] > 0.45 > lim.tcp_position(REACH_DOWN)[2]
    dut, sim, ctx = _limiter(lim)
    dut.GetInputPort("position").FixValue(ctx, REACH_DOWN)
    zs = []
    for k in range(1, 500):
        sim.AdvanceTo(k * PERIOD)
        zs.append(lim.tcp_position(dut.GetOutputPort("position").Eval(ctx))[2])
    assert min(zs) >= 0.45 - 1e-12
    assert zs[-1] < 0.45 + 0.01  # it went as far as the box allows
    status = dut.GetOutputPort("status").Eval(ctx)
    assert status.workspace_blocked and status.counts["workspace_blocked"] > 100


def test_outside_the_box_it_only_moves_back_in():
    lim = ArmLimits.from_scenario(Scenario(), dc.replace(Hardware(), workspace_max=[0.85, 0.6, 0.45]))
    assert lim.outside_distance(Q0) > 0.03  # the ready pose is above this box
    dut, sim, ctx = _limiter(lim)
    dut.GetInputPort("position").FixValue(ctx, REACH_UP)  # further out: refused
    sim.AdvanceTo(0.2)
    np.testing.assert_array_equal(dut.GetOutputPort("position").Eval(ctx), Q0)
    dut.GetInputPort("position").FixValue(ctx, REACH_DOWN)  # back in: allowed
    d = []
    for k in range(1, 300):
        sim.AdvanceTo(0.2 + k * PERIOD)
        d.append(lim.outside_distance(dut.GetOutputPort("position").Eval(ctx)))
    assert d[-1] == 0.0 and np.all(np.diff(d) <= 1e-12)
    np.testing.assert_allclose(dut.GetOutputPort("position").Eval(ctx), REACH_DOWN, atol=1e-12)


def test_non_finite_requests_hold(limits):
    dut, sim, ctx = _limiter(limits)
    dut.GetInputPort("position").FixValue(ctx, np.full(7, np.nan))
    sim.AdvanceTo(0.1)
    np.testing.assert_array_equal(dut.GetOutputPort("position").Eval(ctx), Q0)
