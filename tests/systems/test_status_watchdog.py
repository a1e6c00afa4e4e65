"""StatusWatchdog: passes the command while the status is fresh and tracked; holds the last measured position
(latched) and reports when the status goes stale, the robot stops tracking, or no status ever came."""

import logging

import numpy as np
from drake import lcmt_panda_status
from pydrake.systems.analysis import Simulator

from h2a_drake.hardware.safety import StatusWatchdog

PERIOD = 0.002


def _status(utime: int, q, q_desired=None):
    msg = lcmt_panda_status()
    msg.utime = int(utime)
    msg.num_joints = 7
    msg.joint_position = list(map(float, q))
    msg.joint_position_desired = list(map(float, q if q_desired is None else q_desired))
    msg.joint_velocity = [0.0] * 7
    return msg


def _watchdog(timeout=0.05, max_err=0.1):
    dut = StatusWatchdog(PERIOD, timeout, max_err)
    sim = Simulator(dut)
    return dut, sim, sim.get_mutable_context()


def test_fresh_status_passes_the_command_through():
    dut, sim, ctx = _watchdog()
    q_meas = np.linspace(0, 0.6, 7)
    for k in range(60):  # 120 ms with a new status every period
        t = k * PERIOD
        dut.GetInputPort("panda_status").FixValue(ctx, _status(1000 * k, q_meas))
        dut.GetInputPort("position").FixValue(ctx, q_meas + 0.01 * k)
        sim.AdvanceTo(t)
    status = dut.GetOutputPort("status").Eval(ctx)
    assert status.ok and status.reason == "ok" and status.status_age_s <= PERIOD + 1e-12
    np.testing.assert_array_equal(dut.GetOutputPort("position").Eval(ctx), q_meas + 0.01 * 59)
    assert dut.GetOutputPort("fault").Eval(ctx)[0] == 0


def test_stale_status_latches_a_hold_of_the_last_measured_position(caplog):
    dut, sim, ctx = _watchdog(timeout=0.05)
    q_last = np.full(7, 0.3)
    dut.GetInputPort("position").FixValue(ctx, np.zeros(7))
    for k in range(11):  # fresh until t = 20 ms
        dut.GetInputPort("panda_status").FixValue(ctx, _status(1000 * k, q_last - 0.001 * (10 - k)))
        sim.AdvanceTo(k * PERIOD)
    with caplog.at_level(logging.WARNING, logger="h2a_drake.hardware"):
        sim.AdvanceTo(0.020 + 0.048)  # 48 ms without a new status: still ok
        assert dut.GetOutputPort("status").Eval(ctx).ok
        sim.AdvanceTo(0.020 + 0.054)  # past 50 ms
        status = dut.GetOutputPort("status").Eval(ctx)
    assert not status.ok and status.reason == "stale_status"
    assert 0.070 <= status.fault_time_s <= 0.074
    np.testing.assert_array_equal(dut.GetOutputPort("position").Eval(ctx), q_last)
    np.testing.assert_array_equal(status.q_hold, q_last)
    assert dut.GetOutputPort("fault").Eval(ctx)[0] == 1
    assert [r for r in caplog.records if "stale_status" in r.getMessage()], "no warning line logged"
    # Statuses resume and the request moves: the hold stays (latched).
    for k in range(11, 40):
        dut.GetInputPort("panda_status").FixValue(ctx, _status(1000 * k + 10**6, np.zeros(7)))
        dut.GetInputPort("position").FixValue(ctx, np.full(7, -1.0))
        sim.AdvanceTo(0.08 + k * PERIOD)
    np.testing.assert_array_equal(dut.GetOutputPort("position").Eval(ctx), q_last)
    assert dut.GetOutputPort("status").Eval(ctx).reason == "stale_status"


def test_tracking_error_beyond_the_bound_holds():
    dut, sim, ctx = _watchdog(max_err=0.1)
    q = np.zeros(7)
    dut.GetInputPort("position").FixValue(ctx, np.full(7, 0.5))
    for k in range(10):
        dut.GetInputPort("panda_status").FixValue(ctx, _status(k, q, q + 0.09))  # within the bound
        sim.AdvanceTo(k * PERIOD)
    assert dut.GetOutputPort("status").Eval(ctx).ok
    blocked = q.copy()
    blocked[3] = 0.02
    desired = q.copy()
    desired[3] = 0.15  # 0.13 rad behind
    dut.GetInputPort("panda_status").FixValue(ctx, _status(100, blocked, desired))
    sim.AdvanceTo(12 * PERIOD)
    status = dut.GetOutputPort("status").Eval(ctx)
    assert status.reason == "tracking_error" and abs(status.tracking_error_rad - 0.13) < 1e-9
    np.testing.assert_array_equal(dut.GetOutputPort("position").Eval(ctx), blocked)


def test_no_status_at_all_is_reported_without_inventing_a_hold():
    dut, sim, ctx = _watchdog(timeout=0.05)
    request = np.full(7, 0.2)
    dut.GetInputPort("position").FixValue(ctx, request)
    dut.GetInputPort("panda_status").FixValue(ctx, lcmt_panda_status())  # the subscriber's empty default
    sim.AdvanceTo(0.06)
    status = dut.GetOutputPort("status").Eval(ctx)
    assert status.reason == "no_status" and status.q_hold is None and not np.isfinite(status.status_age_s)
    np.testing.assert_array_equal(dut.GetOutputPort("position").Eval(ctx), request)
