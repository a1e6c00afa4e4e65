"""A scripted motion: end-effector and joint-space moves turned into timed arm and hand trajectories.

The privileged solver writes its plans as a :class:`MotionScript`; :func:`execute_script` runs one in
the simulation through the station's ``arm.position`` and ``hand.command`` ports only.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from h2a_drake import ports
from h2a_drake.planning.ik import PlanningModel, solve_pose_ik


class PlanFailure(Exception):
    """A scripted plan cannot be realised (e.g. IK fails for a named waypoint)."""


def min_jerk(s: np.ndarray) -> np.ndarray:
    """The minimum-jerk time scaling 10s³ − 15s⁴ + 6s⁵ on s ∈ [0, 1]."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def interpolate_pose(X_a: RigidTransform, X_b: RigidTransform, s: float) -> RigidTransform:
    """Screw-free interpolation: linear in translation, slerp in rotation."""
    qa = X_a.rotation().ToQuaternion()
    qb = X_b.rotation().ToQuaternion()
    q = qa.slerp(s, qb)
    from pydrake.math import RotationMatrix

    p = (1 - s) * X_a.translation() + s * X_b.translation()
    return RigidTransform(RotationMatrix(q), p)


@dc.dataclass
class MotionScript:
    model: PlanningModel
    q_start: np.ndarray
    width_start: float = 0.08
    samples_per_second: float = 25.0
    times: list = dc.field(default_factory=list)
    qs: list = dc.field(default_factory=list)
    widths: list = dc.field(default_factory=list)
    events: dict = dc.field(default_factory=dict)

    def __post_init__(self):
        self.times = [0.0]
        self.qs = [np.asarray(self.q_start, float)]
        self.widths = [float(self.width_start)]

    @property
    def t(self) -> float:
        return self.times[-1]

    @property
    def q(self) -> np.ndarray:
        return self.qs[-1]

    @property
    def width(self) -> float:
        return self.widths[-1]

    def mark(self, name: str) -> None:
        self.events[name] = self.t

    def _n(self, duration: float) -> int:
        return max(2, int(np.ceil(duration * self.samples_per_second)))

    def hold(self, duration: float) -> "MotionScript":
        self.times.append(self.t + duration)
        self.qs.append(self.q)
        self.widths.append(self.width)
        return self

    def set_width(self, width: float, duration: float = 0.6) -> "MotionScript":
        self.times.append(self.t + duration)
        self.qs.append(self.q)
        self.widths.append(float(width))
        return self

    #: Free joint-space moves keep the TCP at least this high above the table (None: no check); the
    #: planner raises it while an object hangs below the hand.
    min_tcp_height: float | None = None

    def check_path(self, q_a: np.ndarray, q_b: np.ndarray, label: str, max_step: float = 0.03) -> None:
        """Raises PlanFailure if the straight joint-space segment passes through self-collision, or takes
        the TCP below ``min_tcp_height``."""
        from h2a_drake.planning.ik import forward_kinematics

        n = max(2, int(np.ceil(np.max(np.abs(q_b - q_a)) / max_step)) + 1)
        for s in np.linspace(0.0, 1.0, n):
            q = q_a + s * (q_b - q_a)
            if self.model.in_self_collision(q, finger_width=max(self.width, 0.0)):
                raise PlanFailure(f"self_collision on {label} at s={s:.2f}")
            if self.min_tcp_height is not None and 0.0 < s < 1.0:
                z = forward_kinematics(self.model, q).translation()[2]
                if z < self.min_tcp_height:
                    raise PlanFailure(f"tcp_too_low on {label} at s={s:.2f} ({z:.3f} m)")

    def move_joints(self, q_goal: np.ndarray, duration: float, label: str = "joint_move") -> "MotionScript":
        q_a, t_a = self.q, self.t
        self.check_path(q_a, np.asarray(q_goal, float), label)
        n = self._n(duration)
        for s in np.linspace(0, 1, n + 1)[1:]:
            self.times.append(t_a + s * duration)
            self.qs.append(q_a + min_jerk(s) * (np.asarray(q_goal) - q_a))
            self.widths.append(self.width)
        return self

    def ik(self, X_WE: RigidTransform, label: str, q_seed: np.ndarray | None = None,
           nominal: bool = False, restarts: int = 6, pos_tol: float = 1e-3,
           rot_tol: float = np.deg2rad(1.0)) -> np.ndarray:
        """IK seeded from ``q_seed`` (default: the current joints); ``nominal`` seeds from the start pose
        turned towards the target instead (for free-space moves to far poses)."""
        seed = self.q if q_seed is None else q_seed
        if nominal:
            seed = np.asarray(self.q_start, float).copy()
            p = X_WE.translation()
            seed[0] = np.arctan2(p[1], p[0])
        q, ok, residual = solve_pose_ik(self.model, X_WE, seed, finger_width=max(self.width, 0.0),
                                        num_restarts=restarts, pos_tol=pos_tol, rot_tol=rot_tol)
        if not ok:
            raise PlanFailure(f"ik_failed at {label} (residual {residual:.3f})")
        return q

    def move_to_pose(self, X_WE: RigidTransform, duration: float, label: str,
                     nominal: bool = False) -> "MotionScript":
        """Joint-space (min-jerk) move to the IK solution of ``X_WE`` (see :meth:`ik` for the seed)."""
        return self.move_joints(self.ik(X_WE, label, nominal=nominal), duration, label)

    def move_along_poses(self, X_WE_path: list[RigidTransform], duration: float, label: str,
                         max_joint_step: float = 0.35, pos_tol: float = 1e-3,
                         rot_tol: float = np.deg2rad(1.0)) -> "MotionScript":
        """Follows a sequence of TCP poses (IK per pose, each seeded by the previous), timed min-jerk."""
        q_path = []
        q_seed = self.q
        for i, X in enumerate(X_WE_path):
            q = self.ik(X, f"{label}[{i}]", q_seed, restarts=0, pos_tol=pos_tol, rot_tol=rot_tol)
            if np.max(np.abs(q - q_seed)) > max_joint_step:
                raise PlanFailure(f"ik_discontinuous at {label}[{i}] (joint jump {np.max(np.abs(q - q_seed)):.2f} rad)")
            q_path.append(q)
            q_seed = q
        t_a = self.t
        s_grid = np.linspace(0, 1, len(q_path) + 1)[1:]
        for s, q in zip(s_grid, q_path):
            self.times.append(t_a + min_jerk_inverse_time(s) * duration)
            self.qs.append(q)
            self.widths.append(self.width)
        return self

    def line_to_pose(self, X_WE_goal: RigidTransform, duration: float, label: str, steps: int = 10) -> "MotionScript":
        X_a = self.current_pose()
        path = [interpolate_pose(X_a, X_WE_goal, min_jerk(s)) for s in np.linspace(0, 1, steps + 1)[1:]]
        q_path = []
        q_seed = self.q
        for i, X in enumerate(path):
            q = self.ik(X, f"{label}[{i}]", q_seed, restarts=1)
            q_path.append(q)
            q_seed = q
        t_a = self.t
        for s, q in zip(np.linspace(0, 1, steps + 1)[1:], q_path):
            self.times.append(t_a + s * duration)
            self.qs.append(q)
            self.widths.append(self.width)
        return self

    def current_pose(self) -> RigidTransform:
        from h2a_drake.planning.ik import forward_kinematics

        return forward_kinematics(self.model, self.q)

    def trajectories(self) -> tuple[PiecewisePolynomial, PiecewisePolynomial]:
        t = np.asarray(self.times)
        keep = np.concatenate([[True], np.diff(t) > 1e-6])
        t = t[keep]
        Q = np.asarray(self.qs)[keep].T
        W = np.asarray(self.widths)[keep][None, :]
        return PiecewisePolynomial.FirstOrderHold(t, Q), PiecewisePolynomial.FirstOrderHold(t, W)


def min_jerk_inverse_time(s: float) -> float:
    """Time fraction at which min_jerk reaches ``s`` (so equally spaced poses get min-jerk timing)."""
    lo, hi = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if min_jerk(np.array(mid)) < s:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def script_diagram(station, script: MotionScript):
    """(diagram, end time): the script's arm and hand trajectories into ``station``'s ``arm.position`` and
    ``hand.command`` (a simulation station or the hardware one alike)."""
    q_traj, w_traj = script.trajectories()
    builder = DiagramBuilder()
    builder.AddSystem(station)
    q_src = builder.AddNamedSystem("arm_trajectory", TrajectorySource(q_traj))
    w_src = builder.AddNamedSystem("hand_trajectory", TrajectorySource(w_traj))
    builder.Connect(q_src.get_output_port(), station.GetInputPort(ports.ARM_POSITION))
    builder.Connect(w_src.get_output_port(), station.GetInputPort(ports.HAND_COMMAND))
    return builder.Build(), q_traj.end_time()


def execute_script(station, script: MotionScript, extra_time: float = 0.0, *, realtime_rate: float = 0.0,
                   meshcat=None):
    """Simulates ``station`` driven by the script; returns (simulator, station_context)."""
    diagram, t_end = script_diagram(station, script)
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    if meshcat is not None:
        meshcat.StartRecording()
    simulator.Initialize()
    simulator.AdvanceTo(t_end + extra_time)
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    station_context = station.GetMyContextFromRoot(simulator.get_context())
    return simulator, station_context
