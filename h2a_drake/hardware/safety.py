"""The hardware path's safety layer, between the application's ``arm.position`` and the wire.

``arm.position`` → :class:`StatusWatchdog` → :class:`CommandLimiter` → the command publisher. Both read the
raw ``lcmt_panda_status`` (decoded in Python), so neither depends on the other's output for its checks.

* :class:`StatusWatchdog` passes the command through until the robot's status is stale (no new message for
  more than ``status_timeout_s``) or the robot's own tracking error (``joint_position_desired`` −
  ``joint_position`` of the status: what the driver was told against where the arm is) exceeds
  ``max_tracking_error_rad``. Then it latches a fault, holds the last measured position, reports it on its
  ``status`` and ``fault`` ports and logs one warning line. The fault stays until the controller restarts.
* :class:`HandHold` freezes the hand's command while the watchdog is faulted (a held object stays held).
* :class:`CommandLimiter` sends nothing before a measured position exists, then moves its command towards
  the requested one within the joint position limits (less a margin) and the joint velocity limits, and
  refuses steps that take the TCP out of (or further out of) a box in the world frame.

The limits are the prepared Panda URDF's (Franka's published joint and velocity limits), read through a
MultibodyPlant; the TCP comes from :class:`h2a_drake.planning.kinematics.BatchedKinematics` on that plant.
"""

from __future__ import annotations

import dataclasses as dc
import logging

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from h2a_drake.hardware import LOGGER_NAME

log = logging.getLogger(LOGGER_NAME)

N_JOINTS = 7


def _empty_status():
    from drake import lcmt_panda_status

    return lcmt_panda_status()


def _has_joints(msg) -> bool:
    return int(msg.num_joints) == N_JOINTS and len(msg.joint_position) == N_JOINTS


# ------------------------------------------------------------------------------------------------------
# Limits
# ------------------------------------------------------------------------------------------------------
@dc.dataclass
class ArmLimits:
    """Joint position and velocity limits and the TCP workspace box (world frame) of the Panda."""

    q_lower: np.ndarray
    q_upper: np.ndarray
    v_max: np.ndarray
    workspace_min: np.ndarray
    workspace_max: np.ndarray
    kinematics: object  # BatchedKinematics (numpy FK of the TCP)

    @classmethod
    def from_scenario(cls, scenario, hardware) -> "ArmLimits":
        """The prepared URDF's limits (less ``joint_limit_margin_rad``, velocities times ``velocity_limit_scale``)
        and the box ``hardware.workspace_min/max``, for the arm at ``scenario.robot.X_WBase``."""
        from pydrake.multibody.plant import MultibodyPlant

        from h2a_drake.planning.kinematics import BatchedKinematics
        from h2a_drake.robots.panda import add_panda

        plant = MultibodyPlant(0.0)
        panda = add_panda(plant, scenario.robot.X_WBase.GetDeterministicValue(), with_hand=True)
        plant.Finalize()
        joints = [plant.GetJointByName(n, panda.arm) for n in panda.arm_joint_names]
        q_idx = [j.position_start() for j in joints]
        v_idx = [j.velocity_start() for j in joints]
        margin = float(hardware.joint_limit_margin_rad)
        kin = BatchedKinematics.from_plant(plant, panda.arm, panda.arm_joint_names, panda.ee_frame,
                                           plant.GetDefaultPositions())
        return cls(q_lower=plant.GetPositionLowerLimits()[q_idx] + margin,
                   q_upper=plant.GetPositionUpperLimits()[q_idx] - margin,
                   v_max=plant.GetVelocityUpperLimits()[v_idx] * float(hardware.velocity_limit_scale),
                   workspace_min=np.asarray(hardware.workspace_min, float),
                   workspace_max=np.asarray(hardware.workspace_max, float),
                   kinematics=kin)

    def tcp_position(self, q: np.ndarray) -> np.ndarray:
        return self.kinematics.tcp_pose(np.asarray(q, float)[None])[0, :3, 3]

    def outside_distance(self, q: np.ndarray) -> float:
        """How far (m) the TCP at ``q`` is outside the workspace box (0 inside)."""
        p = self.tcp_position(q)
        d = np.maximum(self.workspace_min - p, 0.0) + np.maximum(p - self.workspace_max, 0.0)
        return float(np.linalg.norm(d))


@dc.dataclass
class LimiterStatus:
    ready: bool  # a measured position exists: commands may be sent
    position_clipped: bool  # this period: the request was outside the joint limits
    velocity_clipped: bool  # ... needed more than the velocity limits allow
    workspace_blocked: bool  # ... would have taken the TCP out of the box (the command stayed put)
    counts: dict  # periods with each of the above so far


class CommandLimiter(LeafSystem):
    """Joint position, joint velocity and TCP workspace limits on the arm's position command.

    Each ``period``: the requested position is clipped to the joint limits; the step from the last command
    towards it is scaled down (as a whole, keeping its direction) until no joint moves more than
    ``v_max · period``; and a step that would take the TCP out of the workspace box
    (or further out, if it already is) is refused, the command staying where it was. The first command is the
    measured position of the first status; before any status ``position`` cannot be evaluated (it raises,
    so that nothing unchecked can ever be sent) and ``ready`` is 0.

    .. pydrake_system::

        name: CommandLimiter
        input_ports:
        - position
        - panda_status
        output_ports:
        - position
        - ready
        - status
    """

    def __init__(self, limits: ArmLimits, period: float):
        super().__init__()
        self._limits = limits
        self._period = float(period)
        n = N_JOINTS
        self._request = self.DeclareVectorInputPort("position", n)
        self._status_in = self.DeclareAbstractInputPort("panda_status", AbstractValue.Make(_empty_status()))
        # State: q (n), initialised, three flags of the last period, three counters.
        self._x = self.DeclareDiscreteState(n + 7)
        self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._Update)
        deps = {self.xd_ticket(), self._status_in.ticket()}
        self.DeclareVectorOutputPort("position", n, self._CalcPosition, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("ready", 1, self._CalcReady, prerequisites_of_calc=deps)
        self.DeclareAbstractOutputPort(
            "status", lambda: AbstractValue.Make(LimiterStatus(False, False, False, False, {})), self._CalcStatus,
            prerequisites_of_calc=deps)

    @property
    def limits(self) -> ArmLimits:
        return self._limits

    def step(self, q_prev: np.ndarray, q_request: np.ndarray) -> tuple[np.ndarray, bool, bool, bool]:
        """One period of the limits: (new command, position clipped, velocity clipped, workspace blocked)."""
        L = self._limits
        if not np.all(np.isfinite(q_request)):
            return q_prev.copy(), True, False, False
        target = np.clip(q_request, L.q_lower, L.q_upper)
        pos_clipped = bool(np.any(target != q_request))
        # Scaled as a whole (not per joint), so that a limited step stays on the requested joint-space line.
        delta = target - q_prev
        ratio = float(np.max(np.abs(delta) / (L.v_max * self._period)))
        vel_clipped = ratio > 1.0 + 1e-9
        step = delta / ratio if vel_clipped else delta
        q_new = q_prev + step
        blocked = False
        if np.any(step != 0.0):
            d_new = L.outside_distance(q_new)
            if d_new > 0.0 and d_new > L.outside_distance(q_prev) - 1e-12:
                q_new, blocked = q_prev.copy(), True
        return q_new, pos_clipped, vel_clipped, blocked

    def _Update(self, context, discrete_state):
        n = N_JOINTS
        x = context.get_discrete_state(self._x).get_value().copy()
        if x[n] < 0.5:
            msg = self._status_in.Eval(context)
            if not _has_joints(msg):
                return
            x[:n] = np.asarray(msg.joint_position, float)
            x[n] = 1.0
        q_new, pc, vc, wb = self.step(x[:n], self._request.Eval(context))
        x[:n] = q_new
        x[n + 1:n + 4] = [pc, vc, wb]
        x[n + 4:n + 7] += [pc, vc, wb]
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)

    def _measured_or_raise(self, context) -> np.ndarray:
        msg = self._status_in.Eval(context)
        if not _has_joints(msg):
            raise RuntimeError("CommandLimiter: no lcmt_panda_status received yet; refusing to command the arm")
        return np.asarray(msg.joint_position, float)

    def _CalcPosition(self, context, output: BasicVector):
        x = context.get_discrete_state(self._x).get_value()
        output.SetFromVector(x[:N_JOINTS] if x[N_JOINTS] > 0.5 else self._measured_or_raise(context))

    def _CalcReady(self, context, output: BasicVector):
        x = context.get_discrete_state(self._x).get_value()
        output.SetAtIndex(0, 1.0 if x[N_JOINTS] > 0.5 or _has_joints(self._status_in.Eval(context)) else 0.0)

    def _CalcStatus(self, context, output):
        n = N_JOINTS
        x = context.get_discrete_state(self._x).get_value()
        ready = x[n] > 0.5 or _has_joints(self._status_in.Eval(context))
        names = ("position_clipped", "velocity_clipped", "workspace_blocked")
        output.set_value(LimiterStatus(bool(ready), *(bool(v > 0.5) for v in x[n + 1:n + 4]),
                                       {k: int(v) for k, v in zip(names, x[n + 4:n + 7])}))


# ------------------------------------------------------------------------------------------------------
# Watchdog
# ------------------------------------------------------------------------------------------------------
FAULT_NONE, FAULT_STALE, FAULT_TRACKING, FAULT_NO_STATUS = 0, 1, 2, 3
FAULT_NAMES = {FAULT_NONE: "ok", FAULT_STALE: "stale_status", FAULT_TRACKING: "tracking_error",
               FAULT_NO_STATUS: "no_status"}


@dc.dataclass
class WatchdogStatus:
    ok: bool
    reason: str  # "ok", "stale_status", "tracking_error" or "no_status"
    status_age_s: float  # controller time since the last new status (inf before the first)
    tracking_error_rad: float  # max |joint_position_desired - joint_position| of the last status
    fault_time_s: float  # when the fault latched (nan while ok)
    q_hold: np.ndarray | None  # the held position while faulted


class StatusWatchdog(LeafSystem):
    """Holds the arm where it was last measured when the robot's status goes stale or it stops tracking.

    Every ``period`` it looks at the latest ``lcmt_panda_status``: a message is new when its ``utime``
    changed; its age is the controller time since the last new one. It latches a fault when the age exceeds
    ``status_timeout_s`` (``stale_status``; ``no_status`` if none ever came) or the status's tracking error
    exceeds ``max_tracking_error_rad`` (``tracking_error``). Once faulted, ``position`` is the last measured
    joint position instead of the request, ``fault`` is the fault code (0 ok, 1 stale, 2 tracking, 3 no
    status) and one warning line goes to the ``h2a_drake.hardware`` logger.

    .. pydrake_system::

        name: StatusWatchdog
        input_ports:
        - position
        - panda_status
        output_ports:
        - position
        - fault
        - status
    """

    def __init__(self, period: float, status_timeout_s: float = 0.05, max_tracking_error_rad: float = 0.1):
        super().__init__()
        self._timeout = float(status_timeout_s)
        self._max_err = float(max_tracking_error_rad)
        n = N_JOINTS
        self._request = self.DeclareVectorInputPort("position", n)
        self._status_in = self.DeclareAbstractInputPort("panda_status", AbstractValue.Make(_empty_status()))
        # State: fault, fault time, seen, last utime, time of the last new status, age, error, q_hold (n).
        self._x = self.DeclareDiscreteState(np.concatenate([[0.0, np.nan, 0.0, -1.0, 0.0, np.inf, 0.0],
                                                            np.zeros(n)]))
        self.DeclarePeriodicDiscreteUpdateEvent(float(period), 0.0, self._Update)
        self.DeclareVectorOutputPort("position", n, self._CalcPosition,
                                     prerequisites_of_calc={self.xd_ticket(), self._request.ticket()})
        self.DeclareVectorOutputPort("fault", 1, self._CalcFault, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareAbstractOutputPort(
            "status", lambda: AbstractValue.Make(WatchdogStatus(True, "ok", np.inf, 0.0, np.nan, None)),
            self._CalcStatus, prerequisites_of_calc={self.xd_ticket()})

    def _Update(self, context, discrete_state):
        x = context.get_discrete_state(self._x).get_value().copy()
        t = context.get_time()
        msg = self._status_in.Eval(context)
        fault, _t_fault, seen, last_utime, t_new = int(x[0]), x[1], x[2] > 0.5, x[3], x[4]
        if _has_joints(msg) and (not seen or int(msg.utime) != int(last_utime)):
            seen, last_utime, t_new = True, float(msg.utime), t
        age = t - t_new if seen else np.inf
        err = 0.0
        if seen and len(msg.joint_position_desired) == N_JOINTS:
            err = float(np.max(np.abs(np.asarray(msg.joint_position_desired) - np.asarray(msg.joint_position))))
        if fault == FAULT_NONE:
            new = FAULT_NONE
            if not seen and t > self._timeout:
                new = FAULT_NO_STATUS
            elif seen and age > self._timeout:
                new = FAULT_STALE
            elif seen and err > self._max_err:
                new = FAULT_TRACKING
            if new != FAULT_NONE:
                x[0], x[1] = new, t
                if seen:
                    x[7:] = np.asarray(msg.joint_position, float)
                log.warning("arm watchdog: %s at t=%.3f s (status age %.3f s, tracking error %.3f rad); "
                            "holding the last measured position", FAULT_NAMES[new], t, age, err)
        x[2], x[3], x[4], x[5], x[6] = float(seen), last_utime, t_new, age, err
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)

    def _holding(self, x) -> bool:
        # A "no status" fault has no measured position to hold; the limiter refuses to command then anyway.
        return int(x[0]) != FAULT_NONE and x[2] > 0.5

    def _CalcPosition(self, context, output: BasicVector):
        x = context.get_discrete_state(self._x).get_value()
        output.SetFromVector(x[7:] if self._holding(x) else self._request.Eval(context))

    def _CalcFault(self, context, output: BasicVector):
        output.SetAtIndex(0, context.get_discrete_state(self._x).get_value()[0])

    def _CalcStatus(self, context, output):
        x = context.get_discrete_state(self._x).get_value()
        fault = int(x[0])
        output.set_value(WatchdogStatus(fault == FAULT_NONE, FAULT_NAMES[fault], float(x[5]), float(x[6]),
                                        float(x[1]), x[7:].copy() if self._holding(x) else None))


class HandHold(LeafSystem):
    """Freezes the hand's command while the arm watchdog is faulted, so that a held object is not released
    (nor a grasp started) while the arm is held; otherwise passes ``hand.command`` through.

    .. pydrake_system::

        name: HandHold
        input_ports:
        - hand.command
        - fault
        output_ports:
        - hand.command
    """

    def __init__(self, period: float, initial_width: float = 0.08):
        super().__init__()
        self._cmd = self.DeclareVectorInputPort("hand.command", 1)
        self._fault = self.DeclareVectorInputPort("fault", 1)
        self._x = self.DeclareDiscreteState([float(initial_width), 0.0])  # last passed command, holding
        self.DeclarePeriodicDiscreteUpdateEvent(float(period), 0.0, self._Update)
        self.DeclareVectorOutputPort("hand.command", 1, self._CalcCommand,
                                     prerequisites_of_calc={self.xd_ticket(), self._cmd.ticket()})

    def _Update(self, context, discrete_state):
        x = context.get_discrete_state(self._x).get_value().copy()
        if x[1] < 0.5 and self._fault.Eval(context)[0] != 0:
            x[1] = 1.0
        if x[1] < 0.5:
            x[0] = self._cmd.Eval(context)[0]
        discrete_state.get_mutable_vector(self._x).SetFromVector(x)

    def _CalcCommand(self, context, output: BasicVector):
        x = context.get_discrete_state(self._x).get_value()
        output.SetAtIndex(0, x[0] if x[1] > 0.5 else self._cmd.Eval(context)[0])
