"""The Executor: a phase sequencer streaming the plan as jerk-limited position commands through ruckig."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from h2a_drake.execution.plan import (
    PANDA_MAX_ACCELERATION,
    PANDA_MAX_JERK,
    PANDA_MAX_VELOCITY,
    ExecutionPlan,
)


@dc.dataclass
class ExecutorParams:
    period: float = 0.01  # control period, s
    velocity_scale: float = 0.5  # fraction of the robot's limits ruckig may use
    acceleration_scale: float = 0.3
    jerk_scale: float = 0.05
    num_joints: int = 7
    #: The robot's joint limits (num_joints each; :func:`h2a_drake.robots.kinds.motion_limits`); None: the
    #: Panda's (Franka's datasheet).
    max_velocity: tuple | None = None
    max_acceleration: tuple | None = None
    max_jerk: tuple | None = None


@dc.dataclass
class ExecutorStatus:
    phase: str  # the current segment's name, "idle" before a plan, "done" after
    segment_index: int
    done: bool


def hand_ramp(width_from: float, width_to: float, elapsed: float, duration: float) -> float:
    """The width command ``elapsed`` s into a hand segment of ``duration`` s: linear from ``width_from`` to
    ``width_to``, held there from the segment's end (a segment of zero duration steps at once)."""
    if duration <= 0.0:
        return float(width_to)
    s = float(np.clip(elapsed / duration, 0.0, 1.0))
    return float(width_from + s * (width_to - width_from))


class Executor(LeafSystem):
    """Sequences an :class:`ExecutionPlan` and streams it through ruckig (single-target, jerk-limited).

    Each control period the reference is the active arm segment sampled one period ahead (position and
    velocity); ruckig moves the commanded state toward it within the velocity, acceleration and jerk limits,
    so the command is smooth even where the plan is not. Hand segments hold the arm and move the width
    command linearly from the width before the segment to the segment's width over its duration (a zero-length
    segment steps it). A step would make the fingers' PD controllers (driven with the command's discrete
    derivative) shut at metres per second, and in the 2 ms contact step they pass into the object they should
    close on instead of squeezing it from outside. Before a plan arrives it holds the measured position.

    .. pydrake_system::

        name: Executor
        input_ports:
        - plan
        - arm.state_estimated
        output_ports:
        - arm.position
        - hand.command
        - status
    """

    def __init__(self, params: ExecutorParams = ExecutorParams(), hand_open_width: float = 0.08):
        super().__init__()
        self._params = params
        n = params.num_joints
        self._n = n
        self._plan_port = self.DeclareAbstractInputPort("plan", AbstractValue.Make(ExecutionPlan([])))
        self._state_port = self.DeclareVectorInputPort("arm.state_estimated", 2 * n)
        # Discrete state: q(n), v(n), a(n), width command, segment index, segment start time, initialised flag,
        # and the width held before the current segment (where a hand segment's ramp starts).
        self._x = self.DeclareDiscreteState(3 * n + 5)
        limits = []
        for given, panda in ((params.max_velocity, PANDA_MAX_VELOCITY), (params.max_acceleration, PANDA_MAX_ACCELERATION),
                             (params.max_jerk, PANDA_MAX_JERK)):
            lim = panda[:n] if given is None else np.asarray(given, float)
            if lim.shape != (n,) or not np.all(lim > 0):
                raise ValueError(f"Executor: need {n} positive joint limits, got {lim.tolist()}")
            limits.append(lim)
        self._vmax = limits[0] * params.velocity_scale
        self._amax = limits[1] * params.acceleration_scale
        self._jmax = limits[2] * params.jerk_scale
        self._open = hand_open_width
        self.DeclarePeriodicDiscreteUpdateEvent(params.period, 0.0, self._Update)
        self.DeclareVectorOutputPort("arm.position", n, self._CalcPosition)
        self.DeclareVectorOutputPort("hand.command", 1, self._CalcHand)
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(ExecutorStatus("idle", -1, False)),
                                       self._CalcStatus)

    # -- state layout -----------------------------------------------------------------------------------
    def _unpack(self, x):
        n = self._n
        return x[:n], x[n:2 * n], x[2 * n:3 * n], x[3 * n], int(x[3 * n + 1]), x[3 * n + 2], x[3 * n + 3] > 0.5

    def _pack(self, q, v, a, width, index, t0, init, width_held):
        return np.concatenate([q, v, a, [width, index, t0, 1.0 if init else 0.0, width_held]])

    def _Update(self, context, discrete_state):
        from ruckig import InputParameter, OutputParameter, Ruckig, RuckigError

        x = context.get_discrete_state(self._x).get_value()
        q, v, a, width, index, t0, init = self._unpack(x)
        held = x[3 * self._n + 4]
        t = context.get_time()
        if not init:
            q = self._state_port.Eval(context)[: self._n].copy()
            v = np.zeros(self._n)
            a = np.zeros(self._n)
            width, index, t0 = self._open, 0, t
            held = width
        plan: ExecutionPlan = self._plan_port.Eval(context)
        target_q, target_v = q, np.zeros(self._n)
        segments = plan.segments
        # Advance through finished segments (a zero-length segment passes at once).
        while index < len(segments) and t - t0 >= segments[index].duration - 1e-9:
            if segments[index].kind == "hand":
                width = held = float(segments[index].width)
            t0 += segments[index].duration
            index += 1
        if index < len(segments):
            seg = segments[index]
            if seg.kind == "arm":
                s = min(t - t0 + self._params.period, seg.q_traj.end_time())
                target_q = seg.q_traj.value(s).ravel()
                target_v = seg.q_traj.EvalDerivative(s, 1).ravel() if s < seg.q_traj.end_time() else np.zeros(self._n)
            elif seg.kind == "hand":
                width = hand_ramp(held, float(seg.width), t - t0 + self._params.period, seg.duration)
        elif segments:
            last_q = plan.q_end()
            if last_q is not None:
                target_q = last_q
        # Round-off motion (|v| ~ 1e-18, |a| ~ 1e-16 after settling on a target) makes ruckig's profile search
        # fail ("error in step 2") with the target equal to the position: such values are zero.
        v = np.where(np.abs(v) < 1e-12, 0.0, v)
        a = np.where(np.abs(a) < 1e-9, 0.0, a)
        inp = InputParameter(self._n)
        inp.current_position, inp.current_velocity, inp.current_acceleration = list(q), list(v), list(a)
        inp.target_position, inp.target_velocity = list(target_q), list(np.clip(target_v, -self._vmax, self._vmax))
        inp.target_acceleration = [0.0] * self._n
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(self._vmax), list(self._amax), list(self._jmax)
        out = OutputParameter(self._n)
        # A fresh calculator each period: a reused Ruckig skips recomputation when its input repeats and
        # would then step a trajectory it never gave this OutputParameter. The state lives in the context.
        try:
            result = int(Ruckig(self._n, self._params.period).update(inp, out))
        except RuckigError:  # raised instead of returned by some inputs
            result = -1
        if result < 0:  # ruckig error (e.g. an unreachable target velocity): hold position
            q_new, v_new, a_new = q, np.zeros(self._n), np.zeros(self._n)
        else:
            q_new, v_new, a_new = map(np.asarray, (out.new_position, out.new_velocity, out.new_acceleration))
        discrete_state.get_mutable_vector(self._x).SetFromVector(
            self._pack(q_new, v_new, a_new, width, index, t0, True, held))

    def _CalcPosition(self, context, output: BasicVector):
        x = context.get_discrete_state(self._x).get_value()
        q, *_rest, init = self._unpack(x)
        output.SetFromVector(q if init else self._state_port.Eval(context)[: self._n])

    def _CalcHand(self, context, output: BasicVector):
        x = context.get_discrete_state(self._x).get_value()
        _q, _v, _a, width, _i, _t0, init = self._unpack(x)
        output.SetFromVector([width if init else self._open])

    def _CalcStatus(self, context, output):
        x = context.get_discrete_state(self._x).get_value()
        _q, _v, _a, _w, index, _t0, init = self._unpack(x)
        segments = self._plan_port.Eval(context).segments
        if not init or not segments:
            output.set_value(ExecutorStatus("idle", -1, False))
        elif index >= len(segments):
            output.set_value(ExecutorStatus("done", index, True))
        else:
            output.set_value(ExecutorStatus(segments[index].name, index, False))
