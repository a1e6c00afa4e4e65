"""Multi-phase motion: free-space connections and interaction paths, with hand commands (issue 6 item 5).

A :class:`PhaseRequest` list is planned in order from the current configuration:

- ``free``: one free-space motion to the phase's last waypoint (the earlier ones are path constraints);
- ``interaction`` (the assembled Γ waypoints of an agent–object or object–object segment): a free-space
  connection to its first waypoint, then the waypoint path itself, timed under the limits as one smooth
  path through the waypoints (or rest-to-rest per stretch, with ``smooth=False`` or when that fails), in a world where the objects touched on purpose are no obstacles (``exclude``) and a grasped tool
  rides on the hand (``attached_points_E``).

While a tool is held, the planning model's fingers stand where they close on it
(:func:`held_finger_width`), not at the open width: PrepareTable's fingers around the 4 cm cookie box stood
2 cm wider on each side than the real ones and ran into the bowl they were lowering the box into (2.4 cm
clear on the ground-truth geometry).

Every phase's timed samples are checked densely against its world; the first that fails ends the plan with
a :class:`PlanResult` naming the phase and the constraint, unless the phase has a ``fallback`` request,
which is then planned in its place.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from h2a_drake.errors import H2AError
from h2a_drake.planning.collision_world import CollisionWorld, CollisionWorldParams, build_collision_world
from h2a_drake.planning.trajopt import (
    TrajOptParams,
    check_dense,
    path_min_distance,
    plan_free_motion,
    time_polyline,
    time_waypoints_smooth,
)


@dc.dataclass
class PhaseRequest:
    """One phase to plan. ``waypoints`` (K,n) configurations of the robot's chain (the Panda n = 7, TIAGo 11;
    one (n,) vector is one waypoint); ``hand_width`` m during the phase."""

    name: str
    kind: str  # "free" | "interaction"
    waypoints: np.ndarray
    hand_width: float = 0.08
    exclude: tuple[str, ...] = ()  # object names (keys of the object clouds) that are no obstacles here
    #: Objects that are no obstacles to the robot itself, where they differ from ``exclude`` (None: the same).
    #: An object–object phase lets the held tool meet its target but not the hand or arm: HangMugTree's hand
    #: swept 2.6 cm into the tree while the mug went onto a branch.
    robot_exclude: tuple[str, ...] | None = None
    #: The robot-only check of ``robot_exclude`` covers the path up to this waypoint (None: all of it): where
    #: the tool settles on its target the hand holding it comes close to the target too.
    robot_check_until: int | None = None
    #: Objects an earlier phase moved: name -> (4,4) rigid transform from the observed cloud to where it lies
    #: during this phase (PrepareTable's bowl stands on the plate when the box is fetched and put into it).
    moved: dict | None = None
    attached: str | None = None  # object name whose cloud rides on the hand (in the TCP frame at grasp time)
    #: Planned instead when this (interaction) phase's path fails its checks, e.g. a Cartesian carry that
    #: would collide falls back to a free-space motion to the same configuration.
    fallback: "PhaseRequest | None" = None
    #: Interaction waypoints timed as one smooth path (Toppra through a shape-preserving cubic) rather than
    #: rest-to-rest per stretch; falls back to rest-to-rest when Toppra fails.
    smooth: bool = True

    def __post_init__(self):
        if self.kind not in ("free", "interaction"):
            raise H2AError(f"phase {self.name!r}: kind must be free or interaction, got {self.kind!r}")
        w = np.atleast_2d(np.asarray(self.waypoints, float)) if np.size(self.waypoints) else np.zeros((0, 7))
        w = w.reshape(-1, w.shape[-1])
        if len(w) == 0 or not np.all(np.isfinite(w)):
            raise H2AError(f"phase {self.name!r}: needs one or more finite waypoints (joint vectors)")
        self.waypoints = w


@dc.dataclass
class PhasePlan:
    name: str
    t: np.ndarray  # (N,) from 0
    q: np.ndarray  # (N,n)
    hand_width: float
    method: str
    min_distance_m: float


@dc.dataclass
class PlanResult:
    success: bool
    reason: str
    phases: list[PhasePlan]
    failed_phase: str = ""
    failed_constraint: str = ""
    #: Which composition this plan is of: 0 the requested one, k the k-th alternative tried after it failed.
    candidate: int = 0
    #: The failure reasons of the compositions tried before this one (or before giving up), in order.
    refused: list = dc.field(default_factory=list)

    def joint_trajectory(self) -> PiecewisePolynomial | None:
        """All phases back to back as one first-order-hold trajectory of the robot's chain."""
        if not self.phases:
            return None
        ts, qs, t0 = [], [], 0.0
        for p in self.phases:
            start = 1 if ts else 0
            ts.append(p.t[start:] + t0)
            qs.append(p.q[start:])
            t0 += p.t[-1]
        t = np.concatenate(ts)
        q = np.vstack(qs)
        keep = np.concatenate([[True], np.diff(t) > 1e-9])
        return PiecewisePolynomial.FirstOrderHold(t[keep], q[keep].T)

    def hand_schedule(self) -> list[tuple[float, float]]:
        """(start time, hand width) per phase."""
        out, t0 = [], 0.0
        for p in self.phases:
            out.append((t0, p.hand_width))
            t0 += p.t[-1]
        return out


class WorldCache:
    """Collision worlds of one scene, built once per (excluded objects, attached object, grasp) key."""

    def __init__(self, scene_points: np.ndarray, object_points: dict[str, np.ndarray] | None,
                 params: CollisionWorldParams, X_WBase=None, robot: str = "panda"):
        self.scene = np.asarray(scene_points, float).reshape(-1, 3)
        self.objects = {k: np.asarray(v, float).reshape(-1, 3) for k, v in (object_points or {}).items()}
        self.params = params
        self.X_WBase = X_WBase
        self.robot = robot
        self._worlds: dict = {}

    def get(self, exclude: tuple[str, ...] = (), attached_E: np.ndarray | None = None, key_extra=None,
            moved: dict | None = None, finger_width: float | None = None) -> CollisionWorld:
        """The world of the scene and every object not excluded, each ``moved`` object's cloud where it was put
        (see :attr:`PhaseRequest.moved`), the fingers held ``finger_width`` apart (None: the params' width)."""
        moved = {k: np.asarray(v, float) for k, v in (moved or {}).items() if k in self.objects and k not in exclude}
        params = self.params if finger_width is None else dc.replace(self.params, finger_width=float(finger_width))
        key = (tuple(sorted(exclude)), key_extra, round(params.finger_width, 5),
               tuple((k, np.round(moved[k], 6).tobytes()) for k in sorted(moved)))
        if key not in self._worlds:
            def placed(k, v):
                T = moved.get(k)
                return v if T is None else v @ T[:3, :3].T + T[:3, 3]

            pts = [self.scene] + [placed(k, v) for k, v in self.objects.items() if k not in exclude]
            self._worlds[key] = build_collision_world(np.vstack(pts), params, X_WBase=self.X_WBase,
                                                      attached_points_E=attached_E, robot=self.robot)
        return self._worlds[key]


#: Clearance added to a held opening (the pads' compliance, the cloud's noise), m, and how far beyond the pads
#: (along x and z in E) points still count as between them (a sparse cloud), m.
HELD_WIDTH_MARGIN, PAD_WINDOW_MARGIN = 0.004, 0.005


def held_finger_width(points_E: np.ndarray, open_width: float, robot: str = "panda") -> float:
    """The finger opening that holds a tool whose cloud is ``points_E`` (N,3) in the TCP frame E (+y the
    closing axis, origin between the pads): twice the 95th percentile of |y| among the points between the
    robot's hand's pads (its :class:`~h2a_drake.grasping.hands.FingerGeometry` ``pad_x``, ``pad_z``, grown
    by :data:`PAD_WINDOW_MARGIN`), plus :data:`HELD_WIDTH_MARGIN`, at most ``open_width``. Fingers close
    symmetrically, so an off-centre tool is held at the width of its farther side. Fewer than 3 points
    between the pads (the grasp holds nothing there): ``open_width``."""
    from h2a_drake.robots.kinds import hand_of

    P = np.asarray(points_E, float).reshape(-1, 3)
    return float(held_finger_widths(P[np.all(np.isfinite(P), axis=1)][None], open_width, hand_of(robot))[0])


def held_finger_widths(P_E: np.ndarray, open_width: float, hand: str = "panda") -> np.ndarray:
    """:func:`held_finger_width` of M grasps at once: tool points P_E (M,N,3), each row in its grasp's TCP
    frame, held by the hand kind ``hand`` (:mod:`h2a_drake.grasping.hands`) -> (M,) openings."""
    from h2a_drake.grasping.hands import get_hand

    g = get_hand(hand).geometry
    P = np.asarray(P_E, float)
    between = (np.abs(P[..., 0]) <= g.pad_x + PAD_WINDOW_MARGIN) & \
        (P[..., 2] >= g.pad_z[0] - PAD_WINDOW_MARGIN) & (P[..., 2] <= g.pad_z[1] + PAD_WINDOW_MARGIN)
    enough = between.sum(axis=-1) >= 3
    y = np.where(between & enough[..., None], np.abs(P[..., 1]), np.nan)
    y[~enough] = 0.0  # no NaN-only rows (their width is the open one)
    w = 2.0 * np.nanquantile(y, 0.95, axis=-1) + HELD_WIDTH_MARGIN
    return np.where(enough, np.clip(w, 0.0, open_width), float(open_width))


def _tool_in_tcp(world: CollisionWorld, q_grasp: np.ndarray, points_W: np.ndarray) -> np.ndarray:
    """A tool cloud, observed in W with the hand at q_grasp, in the TCP frame E."""
    plant = world.plant
    ctx = world.checker.UpdatePositions(world.full_q(q_grasp))
    X_WE = plant.CalcRelativeTransform(ctx, plant.world_frame(), world.handles.ee_frame)
    return X_WE.inverse().multiply(points_W.T).T


def _plan_phase(cache: WorldCache, q_cur: np.ndarray, ph: PhaseRequest, grasp: dict, done: list,
                params: TrajOptParams) -> "list[PhasePlan] | PlanResult":
    """One phase from q_cur: its PhasePlans, or the failing PlanResult (``done`` is read, never changed)."""
    out: list[PhasePlan] = []
    attached_E = None
    if ph.attached:
        params = dc.replace(params, velocity_scale=params.velocity_scale * params.held_velocity_factor,
                            acceleration_scale=params.acceleration_scale * params.held_acceleration_factor)
        if ph.attached not in cache.objects:
            raise H2AError(f"phase {ph.name!r}: no cloud for attached object {ph.attached!r}")
        if ph.attached not in grasp:
            grasp[ph.attached] = _tool_in_tcp(cache.get(), q_cur, cache.objects[ph.attached])
        attached_E = grasp[ph.attached]
    carried = (ph.attached,) if ph.attached else ()
    excl = tuple(ph.exclude) + carried
    fingers = None if attached_E is None else held_finger_width(attached_E, cache.params.finger_width, cache.robot)
    # The free-space connection (or the whole free phase): every object an obstacle but the carried one.
    world_free = cache.get(carried, attached_E, ph.attached, ph.moved, fingers)
    target = ph.waypoints[-1] if ph.kind == "free" else ph.waypoints[0]
    via = list(ph.waypoints[:-1]) if ph.kind == "free" else []
    if np.max(np.abs(target - q_cur)) > 1e-6 or via:
        r = plan_free_motion(world_free, q_cur, target, params, waypoints=via, phase=ph.name)
        if not r.success:
            return PlanResult(False, f"phase {ph.name}: {r.reason}", done + out, ph.name, r.failed_constraint)
        if r.t[-1] - r.t[0] > params.max_phase_duration_s:
            return PlanResult(False, f"phase {ph.name}: its free motion is timed at {r.t[-1] - r.t[0]:.3g} s, over "
                                     f"{params.max_phase_duration_s:g} s", done + out, ph.name, "timing")
        width = ph.hand_width if ph.kind == "free" or not done else done[-1].hand_width
        out.append(PhasePlan(f"{ph.name}.approach" if ph.kind == "interaction" else ph.name, r.t, r.q, width,
                             r.method, r.min_distance_m))
        q_cur = r.q[-1]
    if ph.kind == "interaction" and len(ph.waypoints) > 1:
        world = cache.get(excl, attached_E, ph.attached, ph.moved, fingers)
        lo, hi = world.joint_limits()
        if np.any(ph.waypoints < lo - 1e-9) or np.any(ph.waypoints > hi + 1e-9):
            return PlanResult(False, f"phase {ph.name}: a waypoint violates the joint limits", done + out, ph.name,
                              "joint_limits")
        Q_way = world.full_q(ph.waypoints)
        timed = time_waypoints_smooth(world, Q_way, params, params.dense_step) if ph.smooth else None
        if timed is not None and not check_dense(world, timed[1]).all():
            timed = None  # the smooth path left the checked straight stretches into a collision
        t, Qf = timed if timed is not None else time_polyline(world, Q_way, params, params.dense_step)
        if t[-1] - t[0] > params.max_phase_duration_s:
            return PlanResult(False, f"phase {ph.name}: its path is timed at {t[-1] - t[0]:.3g} s, over "
                                     f"{params.max_phase_duration_s:g} s", done + out, ph.name, "timing")
        free = np.ones(len(Qf), bool) if timed is not None else check_dense(world, Qf)
        if not free.all():
            i = int(np.argmin(free))
            return PlanResult(False, f"phase {ph.name}: the interaction path collides at waypoint sample {i}: "
                                     f"{world.collision_report(world.arm_q(Qf[i]))}", done + out, ph.name,
                              "collision")
        if ph.robot_exclude is not None and set(ph.robot_exclude) | set(carried) != set(excl):
            # The robot alone (no tool riding on it) against what only the tool may touch.
            robot_world = cache.get(tuple(ph.robot_exclude) + carried, None, "robot only", ph.moved, fingers)
            arm = world.arm_q(Qf)
            n = len(arm)
            if ph.robot_check_until is not None and ph.robot_check_until < len(ph.waypoints) - 1:
                w = ph.waypoints[max(ph.robot_check_until, 0)]
                n = int(np.argmin(np.linalg.norm(arm - w[None], axis=1))) + 1
            hits = ~check_dense(robot_world, robot_world.full_q(arm[:n]))
            if hits.any():
                i = int(np.argmax(hits))
                touched = sorted(set(excl) - set(ph.robot_exclude) - set(carried))
                return PlanResult(False, f"phase {ph.name}: the robot itself runs into {', '.join(touched)} at "
                                         f"waypoint sample {i}: "
                                         f"{robot_world.collision_report(world.arm_q(Qf[i]))}", done + out, ph.name,
                                  "collision")
        out.append(PhasePlan(ph.name, t, world.arm_q(Qf), ph.hand_width,
                             "waypoints (smooth)" if timed is not None else "waypoints",
                             path_min_distance(world, Qf, max_samples=50)))
        q_cur = ph.waypoints[-1]
    return out


def plan_phases(cache: WorldCache, q_start: np.ndarray, phases: list[PhaseRequest],
                params: TrajOptParams | None = None, grasp: dict | None = None) -> PlanResult:
    """Plans the phases in order (module docstring). ``grasp``: object name -> (N,3) cloud in the TCP frame E
    of an object already held at ``q_start`` (by default an attached object's cloud is taken into E where
    the first phase that carries it starts: right for a plan that starts before the grasp)."""
    params = params or TrajOptParams()
    q_cur = np.asarray(q_start, float).reshape(-1)
    for ph in phases:
        if ph.waypoints.shape[1] != q_cur.size:
            raise H2AError(f"phase {ph.name!r}: waypoints of {ph.waypoints.shape[1]} joints for a robot of "
                           f"{q_cur.size}")
    done: list[PhasePlan] = []
    grasp = {k: np.asarray(v, float).reshape(-1, 3) for k, v in (grasp or {}).items()}  # attached -> cloud in E
    for ph in phases:
        attempt = _plan_phase(cache, q_cur, ph, grasp, done, params)
        if isinstance(attempt, PlanResult) and ph.fallback is not None:
            attempt = _plan_phase(cache, q_cur, ph.fallback, grasp, done, params)
        if isinstance(attempt, PlanResult):
            return attempt
        done.extend(attempt)
        q_cur = attempt[-1].q[-1] if attempt else q_cur
    return PlanResult(True, "ok", done)
