"""Safety on the hardware path, end to end against the sim robot: dropped status messages make the watchdog
hold the arm where it was last measured; limits act before the wire, so the robot never sees a command
outside them. (The systems alone: tests/systems/test_status_watchdog.py, test_command_limiter.py.)"""

import dataclasses as dc
import logging

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from h2a_drake import ports
from h2a_drake.config import load_scenario
from h2a_drake.paths import DIAGRAMS_DIR

PERIOD = 0.002


# Every LCM these tests open is in-process (tests/conftest.py: memq_only).
pytestmark = pytest.mark.usefixtures("memq_only")


@pytest.fixture(scope="module")
def hw_scenario():
    s = load_scenario(DIAGRAMS_DIR / "hardware_franka.scenarios.yaml", "pour_in_bowl_S1")
    return dc.replace(s, backend=dc.replace(s.backend, camera_wait_s=0.0))


class _LossyRelay:
    """The wire between the sim robot's status channel and the controller's: forwards every message except
    while ``dropping``, counting what it dropped."""

    def __init__(self, lcm, src: str, dst: str):
        self.dropping = False
        self.dropped = 0
        self._lcm, self._dst = lcm, dst
        lcm.Subscribe(src, self._on)

    def _on(self, data):
        if self.dropping:
            self.dropped += 1
        else:
            self._lcm.Publish(self._dst, data)


def _run(hw_scenario, q_traj, t_end, *, robot_status_channel=None, on_step=None, seed=0, w_traj=None):
    from h2a_drake.hardware.lcm_bus import advance_lockstep, in_process_lcm
    from h2a_drake.hardware.sim_robot import MakeSimRobot
    from h2a_drake.hardware.station import initialize_or_explain
    from h2a_drake.station import MakeStation

    lcm = in_process_lcm("safety")
    robot_scenario = hw_scenario
    if robot_status_channel:
        robot_scenario = dc.replace(hw_scenario, backend=dc.replace(hw_scenario.backend,
                                                                    arm_status_channel=robot_status_channel))
    robot = MakeSimRobot(robot_scenario, seed, lcm=lcm, camera_period_s=0.0)
    station = MakeStation(hw_scenario, lcm=lcm)
    b = DiagramBuilder()
    b.AddSystem(station)
    arm = b.AddSystem(TrajectorySource(q_traj))
    hand = b.AddSystem(TrajectorySource(w_traj or PiecewisePolynomial(np.array([[0.08]]))))
    b.Connect(arm.get_output_port(), station.GetInputPort(ports.ARM_POSITION))
    b.Connect(hand.get_output_port(), station.GetInputPort(ports.HAND_COMMAND))
    controller = b.Build()
    robot_sim, controller_sim = Simulator(robot), Simulator(controller)
    return lcm, robot, station, robot_sim, controller_sim, lambda: (
        robot_sim.Initialize(), initialize_or_explain(controller_sim, station),
        advance_lockstep([controller_sim, robot_sim], t_end, PERIOD,
                         (lambda t: on_step(t, controller_sim, robot_sim)) if on_step else None))


def _measured(robot, robot_sim):
    st = robot.info.station
    return st.GetOutputPort(ports.ARM_STATE_ESTIMATED).Eval(st.GetMyContextFromRoot(robot_sim.get_context()))[:7]


def test_dropped_status_messages_hold_the_arm_where_it_was_last_measured(hw_scenario, caplog):
    q0 = np.asarray(hw_scenario.robot.q0)
    q1 = q0 + np.array([0.5, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    q_traj = PiecewisePolynomial.FirstOrderHold([0.0, 1.0], np.column_stack([q0, q1]))
    drop_from, drop_to, t_end = 0.30, 0.45, 0.80
    log = {}
    relay = None

    def on_step(t, controller_sim, robot_sim):
        relay.dropping = drop_from <= t < drop_to
        if abs(t - drop_from) < 1e-9:
            log["q_at_drop"] = _measured(robot, robot_sim).copy()
        status = station.hardware.watchdog_status(controller_sim.get_context())
        if "trip" not in log and not status.ok:
            log["trip"] = (t, status)

    w_traj = PiecewisePolynomial.ZeroOrderHold([0.0, 0.55, 1.0], np.array([[0.08, 0.02, 0.02]]))  # closes late
    lcm, robot, station, robot_sim, controller_sim, go = _run(
        hw_scenario, q_traj, t_end, robot_status_channel="PANDA_STATUS_RAW", on_step=on_step, w_traj=w_traj)
    relay = _LossyRelay(lcm, "PANDA_STATUS_RAW", hw_scenario.backend.arm_status_channel)
    from drake import lcmt_schunk_wsg_command

    hand_wire = []
    lcm.Subscribe(hw_scenario.backend.hand_command_channel,
                  lambda data: hand_wire.append(lcmt_schunk_wsg_command.decode(data).target_position_mm))
    with caplog.at_level(logging.WARNING, logger="h2a_drake.hardware"):
        go()
    assert relay.dropped >= 70  # 150 ms of 2 ms statuses
    t_trip, status = log["trip"]
    assert status.reason == "stale_status"
    assert drop_from + 0.05 <= t_trip <= drop_from + 0.05 + 3 * PERIOD  # > 50 ms without a status, promptly
    assert any("stale_status" in r.getMessage() for r in caplog.records)
    # The hold is the last measured position, the arm stopped there and stays, although statuses came back
    # and the request moved on by ~0.25 rad.
    np.testing.assert_allclose(status.q_hold, log["q_at_drop"], atol=2e-3)
    final = _measured(robot, robot_sim)
    np.testing.assert_allclose(final, status.q_hold, atol=2e-3)
    assert np.max(np.abs(q_traj.value(t_end).ravel() - final)) > 0.2
    end = station.hardware.watchdog_status(controller_sim.get_context())
    assert end.reason == "stale_status" and end.status_age_s < 0.01  # statuses are back; the hold is latched
    # The hand was frozen too: the request to close (at 0.55 s) never went out.
    assert len(hand_wire) >= 350 and set(hand_wire) == {80.0}


def test_with_every_status_delivered_the_same_motion_is_tracked(hw_scenario):
    """The same motion with every status delivered: no fault, and the robot tracks it (the control case)."""
    q0 = np.asarray(hw_scenario.robot.q0)
    q1 = q0 + np.array([0.5, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    q_traj = PiecewisePolynomial.FirstOrderHold([0.0, 1.0], np.column_stack([q0, q1]))
    lcm, robot, station, robot_sim, controller_sim, go = _run(hw_scenario, q_traj, 0.5)
    go()
    assert station.hardware.watchdog_status(controller_sim.get_context()).ok
    np.testing.assert_allclose(_measured(robot, robot_sim), q_traj.value(0.5).ravel(), atol=0.01)


def test_commands_beyond_the_limits_never_reach_the_robot(hw_scenario):
    """A request past joint 4's limit, at once, and through the table: every command on the wire is within
    the joint limits less the margin, steps at most at the velocity limits, and keeps the TCP in the box; the
    robot stops there."""
    from drake import lcmt_panda_command

    from h2a_drake.hardware.safety import ArmLimits

    limits = ArmLimits.from_scenario(hw_scenario, hw_scenario.backend)
    q0 = np.asarray(hw_scenario.robot.q0)
    target = q0.copy()
    target[1], target[3] = 1.7, 0.5  # joint 4 beyond its limit (-0.07); even clipped, the TCP under the table
    assert limits.outside_distance(np.clip(target, limits.q_lower, limits.q_upper)) > 0
    q_traj = PiecewisePolynomial.ZeroOrderHold([0.0, 1.0], np.column_stack([target, target]))
    lcm, robot, station, robot_sim, controller_sim, go = _run(hw_scenario, q_traj, 1.5)
    wire = []
    lcm.Subscribe(hw_scenario.backend.arm_command_channel,
                  lambda data: wire.append(np.asarray(lcmt_panda_command.decode(data).joint_position)))
    go()
    wire = np.array(wire)
    assert len(wire) >= 700
    assert np.all(wire <= limits.q_upper + 1e-12) and np.all(wire >= limits.q_lower - 1e-12)
    assert np.all(np.abs(np.diff(wire, axis=0)) <= limits.v_max * PERIOD * (1 + 1e-9))
    z_min = hw_scenario.backend.workspace_min[2]
    assert min(limits.tcp_position(q)[2] for q in wire) >= z_min - 1e-12
    final = _measured(robot, robot_sim)
    assert abs(limits.tcp_position(final)[2] - z_min) < 0.01  # it went as far as the box allows
    counts = station.hardware.limiter_status(controller_sim.get_context()).counts
    assert counts["velocity_clipped"] > 0 and counts["position_clipped"] > 0 and counts["workspace_blocked"] > 0
