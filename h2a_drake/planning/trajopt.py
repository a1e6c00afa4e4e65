"""Free-space motion planning of the Panda in the point-cloud collision world (paper §4; issue 6 item 5).

:func:`plan_free_motion` returns a timed joint trajectory from ``q_start`` to ``q_goal``, through optional
interaction waypoints, that is collision-free on a dense re-check, or a structured failure:

1. start, goal and waypoints are checked (joint limits, collision): one in collision fails at once, with a
   reason naming the bodies;
2. the straight joint-space line is used when the checker's edge check (every ``dense_step``) passes;
3. otherwise RRT-Connect over the SceneGraphCollisionChecker (coarse edge steps, padded by the optimiser's
   minimum distance when the ends allow it), shortcut, seeds Drake's
   :class:`KinematicTrajectoryOptimization` (B-spline): position and velocity bounds (acceleration bounds
   optional), zero end velocities, the waypoints as path constraints, a minimum distance to the world
   (MinimumDistanceLowerBoundConstraint) at ``num_collision_samples`` path samples, minimising duration
   and path length; without an RRT path the straight line seeds it;
4. the optimised path is re-checked densely (every ``dense_step`` rad on the worst joint) and a
   minimum-distance constraint is added where it fails, re-solving warm-started, until the dense check
   passes (a few samples let the path cut corners between them) or the optimisation budget is spent;
5. when the optimisation fails, the shortcut RRT polyline itself is used if it passes the fine edge checks
   (timed rest-to-rest per segment);
6. timing: Drake's Toppra (time-optimal under velocity and acceleration limits) for the smooth path; a
   rest-to-rest trapezoidal profile per segment for a polyline. The timed trajectory is sampled so that no
   joint moves more than ``dense_step`` between samples, and those samples are checked once more.

(ruckig's jerk-limited online setpoints belong to the executor; its free version does single-target
motions only, so nothing here depends on its multi-waypoint mode.)

Configurations are the arm's 7 joints unless named ``*_full`` (the planning plant's 9, fingers held).
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
from pydrake.math import BsplineBasis, KnotVectorType
from pydrake.multibody.inverse_kinematics import MinimumDistanceLowerBoundConstraint
from pydrake.multibody.optimization import CalcGridPointsOptions, Toppra
from pydrake.planning import KinematicTrajectoryOptimization
from pydrake.solvers import SnoptSolver, Solve, SolutionResult
from pydrake.trajectories import BsplineTrajectory, PiecewisePolynomial

from h2a_drake.errors import H2AError
from h2a_drake.planning.collision_world import CollisionWorld

#: Franka Panda joint acceleration limits, rad/s² (datasheet).
PANDA_ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])


@dc.dataclass
class TrajOptParams:
    """Parameters of :func:`plan_free_motion`."""

    num_control_points: int = 10
    spline_order: int = 4
    #: Lower bound on the signed distance to the world (and self) at the constrained samples, m.
    min_distance: float = 0.015
    #: Influence distance of the minimum-distance constraint beyond ``min_distance``, m.
    influence_offset: float = 0.01
    num_collision_samples: int = 25
    #: Rounds of "dense check, add constraints, re-solve" before giving up on a seed.
    max_refine_rounds: int = 5
    #: Largest joint step between densely checked samples, rad.
    dense_step: float = 0.005
    #: Fractions of the Panda's velocity and acceleration limits used.
    velocity_scale: float = 1.0
    acceleration_scale: float = 0.5
    #: Further factors on both while the hand holds an object (phases with ``attached``): a pinched cup
    #: slips under the accelerations an empty hand takes easily.
    held_velocity_factor: float = 0.6
    held_acceleration_factor: float = 0.4
    #: The optimiser shapes the path under these fractions of the timing limits, leaving Toppra room (it
    #: fails on a path already at the limits).
    path_limit_scale: float = 0.5
    #: Add the acceleration bounds in the optimisation (Toppra enforces them on the timed trajectory anyway).
    optimise_acceleration: bool = False
    max_duration_s: float = 20.0
    #: A timed phase longer than this is refused (constraint "timing"), whatever timed it: nothing here takes
    #: a minute, and a timing law that stalls must not become a plan the executor follows for days.
    max_phase_duration_s: float = 60.0
    #: SNOPT tolerances and iteration cap (the path only has to be feasible; Toppra times it).
    snopt_optimality_tol: float = 1e-3
    snopt_feasibility_tol: float = 1e-5
    snopt_major_iterations: int = 60
    #: No refinement round starts after this many seconds of optimisation (the fallbacks take over).
    trajopt_budget_s: float = 2.0
    rrt_step: float = 0.2
    #: Edge-check step of the RRT seed search, rad (coarser than ``dense_step``).
    rrt_edge_step: float = 0.02
    #: Robot–environment padding of the RRT seed search, m (None: ``min_distance``).
    rrt_padding: float | None = None
    rrt_max_nodes: int = 6000
    rrt_time_limit_s: float = 5.0
    shortcut_iterations: int = 60
    seed: int = 0


@dc.dataclass
class FreeMotionResult:
    """A planned free-space motion or a failure.

    ``t`` (N,) and ``q`` (N,7) are the timed trajectory sampled densely (≤ ``dense_step`` per joint between
    samples); ``trajectory`` is a Drake trajectory over the plant's positions (fingers included).
    """

    success: bool
    reason: str
    t: np.ndarray
    q: np.ndarray
    trajectory: object | None
    min_distance_m: float
    method: str
    timings: dict
    phase: str = "free"
    failed_constraint: str = ""

    def to_json(self) -> dict:
        return {"success": bool(self.success), "reason": self.reason, "phase": self.phase,
                "failed_constraint": self.failed_constraint, "method": self.method,
                "duration_s": float(self.t[-1]) if len(self.t) else 0.0,
                "min_distance_m": float(self.min_distance_m), "timings_s": self.timings,
                "t": self.t.tolist(), "q": self.q.tolist()}


def _failure(reason: str, constraint: str, timings: dict, phase: str = "free") -> FreeMotionResult:
    return FreeMotionResult(False, reason, np.zeros(0), np.zeros((0, 7)), None, float("nan"), "none", timings,
                            phase, constraint)


# ----------------------------------------------------------------------------------------------------
# Limits and dense checks
# ----------------------------------------------------------------------------------------------------


def _acceleration_limits(world: CollisionWorld) -> np.ndarray:
    """The robot's joint acceleration limits (the Panda's datasheet; others: :mod:`h2a_drake.robots.kinds`)."""
    if getattr(world, "kind", "panda") == "panda":
        return PANDA_ACCELERATION_LIMITS
    from h2a_drake.robots.kinds import motion_limits

    return motion_limits(world.kind)[1]


def _limits(world: CollisionWorld, params: TrajOptParams):
    plant = world.plant
    nq = plant.num_positions()
    q_lo, q_hi = plant.GetPositionLowerLimits().copy(), plant.GetPositionUpperLimits().copy()
    fi = world.finger_q_indices
    q_lo[fi] = q_hi[fi] = world.q_template[fi]
    v_hi = plant.GetVelocityUpperLimits().copy() * params.velocity_scale
    a_hi = np.full(nq, 1.0)
    a_hi[world.arm_q_indices] = _acceleration_limits(world) * params.acceleration_scale
    v_hi[fi] = 1e-3
    return q_lo, q_hi, v_hi, a_hi


def dense_samples_polyline(Q: np.ndarray, step: float) -> np.ndarray:
    """Linear interpolation of waypoints (N,d) so that no coordinate moves more than ``step`` per sample."""
    Q = np.asarray(Q, float)
    out = [Q[:1]]
    for a, b in zip(Q[:-1], Q[1:]):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step)))
        s = np.arange(1, n + 1)[:, None] / n
        out.append(a + s * (b - a))
    return np.vstack(out)


def dense_samples_trajectory(traj, step: float, n0: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """(times (N,), values (N,nq)) of a trajectory, refined until every coordinate step ≤ ``step``."""
    t0, t1 = traj.start_time(), traj.end_time()
    ts = np.linspace(t0, t1, n0)
    for _ in range(6):
        Q = traj.vector_values(ts).T
        steps = np.max(np.abs(np.diff(Q, axis=0)), axis=1)
        if steps.max(initial=0.0) <= step:
            return ts, Q
        # Subdivide each interval as needed.
        k = np.maximum(1, np.ceil(steps / step * 1.1).astype(int))
        ts = np.concatenate([np.linspace(a, b, n, endpoint=False) for a, b, n in zip(ts[:-1], ts[1:], k)] + [ts[-1:]])
    return ts, traj.vector_values(ts).T


def check_dense(world: CollisionWorld, Q_full: np.ndarray) -> np.ndarray:
    """Collision-free verdict per configuration (N,nq)."""
    return np.asarray(world.checker.CheckConfigsCollisionFree(list(Q_full), parallelize=False), bool)


def path_min_distance(world: CollisionWorld, Q_full: np.ndarray, influence: float = 0.1, max_samples: int = 80) -> float:
    """Smallest robot clearance (m) over the samples (evenly thinned to ``max_samples``); ``influence`` at most."""
    idx = np.unique(np.linspace(0, len(Q_full) - 1, min(len(Q_full), max_samples)).round().astype(int))
    d = influence
    for i in idx:
        c = world.checker.CalcRobotClearance(Q_full[i], influence).distances()
        if len(c):
            d = min(d, float(c.min()))
    return d


# ----------------------------------------------------------------------------------------------------
# Kinematic trajectory optimisation
# ----------------------------------------------------------------------------------------------------


def _make_bspline(params: TrajOptParams, control_points: np.ndarray, duration: float) -> BsplineTrajectory:
    basis = BsplineBasis(params.spline_order, params.num_control_points, KnotVectorType.kClampedUniform, 0.0, duration)
    return BsplineTrajectory(basis, [c.reshape(-1, 1) for c in control_points])


def _resample_polyline(Q: np.ndarray, n: int) -> np.ndarray:
    """n points evenly spaced by arc length along a polyline (N,d)."""
    seg = np.linalg.norm(np.diff(Q, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(Q[:1], n, axis=0)
    u = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(u, s, Q[:, j]) for j in range(Q.shape[1])], axis=1)


def _optimise(world: CollisionWorld, q0: np.ndarray, q1: np.ndarray, guess_Q: np.ndarray, params: TrajOptParams,
              waypoints_full: list[np.ndarray], timings: dict) -> tuple[BsplineTrajectory | None, str]:
    """KinematicTrajectoryOptimization with dense re-check refinement; returns (path or None, reason)."""
    plant = world.plant
    plant_context = world.plant_context
    nq = plant.num_positions()
    q_lo, q_hi, v_hi, a_hi = _limits(world, params)
    v_hi, a_hi = v_hi * params.path_limit_scale, a_hi * params.path_limit_scale
    span = np.max(np.abs(q1 - q0) / v_hi.clip(1e-3))
    duration_guess = float(np.clip(2.0 * span + 0.5, 0.5, params.max_duration_s))
    guess = _make_bspline(params, _resample_polyline(guess_Q, params.num_control_points), duration_guess)
    # The ends are fixed: never ask for more clearance near them than they have.
    d_ends = min(world.clearance(world.arm_q(q0), 0.1), world.clearance(world.arm_q(q1), 0.1))
    bound = float(np.clip(0.8 * d_ends, 1e-3, params.min_distance))
    samples = list(np.linspace(0.0, 1.0, params.num_collision_samples)[1:-1])
    constraint = MinimumDistanceLowerBoundConstraint(plant, bound, plant_context, None, params.influence_offset)
    reason = ""
    t_start = time.perf_counter()
    for round_ in range(params.max_refine_rounds + 1):
        if round_ > 0 and time.perf_counter() - t_start > params.trajopt_budget_s:
            return None, f"{reason}; optimisation budget of {params.trajopt_budget_s:g} s spent"
        trajopt = KinematicTrajectoryOptimization(nq, params.num_control_points, params.spline_order, duration_guess)
        prog = trajopt.get_mutable_prog()
        trajopt.AddDurationCost(1.0)
        trajopt.AddPathLengthCost(1.0)
        trajopt.AddPositionBounds(q_lo, q_hi)
        trajopt.AddVelocityBounds(-v_hi, v_hi)
        trajopt.AddDurationConstraint(0.1, params.max_duration_s)
        trajopt.AddPathPositionConstraint(q0, q0, 0.0)
        trajopt.AddPathPositionConstraint(q1, q1, 1.0)
        trajopt.AddPathVelocityConstraint(np.zeros(nq), np.zeros(nq), 0.0)
        trajopt.AddPathVelocityConstraint(np.zeros(nq), np.zeros(nq), 1.0)
        for k, qw in enumerate(waypoints_full):
            s_w = (k + 1) / (len(waypoints_full) + 1)
            trajopt.AddPathPositionConstraint(qw - 1e-3, qw + 1e-3, s_w)
        for s in samples:
            trajopt.AddPathPositionConstraint(constraint, float(s))
        if params.optimise_acceleration:
            trajopt.AddAccelerationBounds(-a_hi, a_hi)
        trajopt.SetInitialGuess(guess)
        snopt = SnoptSolver().solver_id()
        prog.SetSolverOption(snopt, "Major optimality tolerance", params.snopt_optimality_tol)
        prog.SetSolverOption(snopt, "Major feasibility tolerance", params.snopt_feasibility_tol)
        prog.SetSolverOption(snopt, "Major iterations limit", params.snopt_major_iterations)
        t = time.perf_counter()
        result = Solve(prog)
        timings["trajopt_solve"] = timings.get("trajopt_solve", 0.0) + time.perf_counter() - t
        status = result.get_solution_result()
        if not result.is_success() and status != SolutionResult.kIterationLimit:
            reason = f"trajectory optimisation failed ({status.name}) in round {round_}"
            return None, reason
        path = trajopt.ReconstructTrajectory(result)
        if not result.is_success():
            # An iteration-limited solution is still usable when it checks out: ends, limits, dense check.
            ends = np.array([path.value(path.start_time()).ravel(), path.value(path.end_time()).ravel()])
            cps = np.array([c.ravel() for c in path.control_points()])
            if (np.abs(ends - np.array([q0, q1])).max() > 1e-3 or np.any(cps < q_lo - 1e-3)
                    or np.any(cps > q_hi + 1e-3)):
                reason = f"trajectory optimisation failed ({status.name}) in round {round_}"
                return None, reason
        t = time.perf_counter()
        ts, Q = dense_samples_trajectory(path, params.dense_step)
        free = check_dense(world, Q)
        timings["dense_check"] = timings.get("dense_check", 0.0) + time.perf_counter() - t
        if free.all():
            return path, ""
        # Add constraints at the failing stretches (normalised path parameter) and re-solve warm-started.
        bad = (ts[~free] - path.start_time()) / (path.end_time() - path.start_time())
        new = np.unique(np.round(bad, 3))
        if len(new) > 12:
            new = new[np.linspace(0, len(new) - 1, 12).round().astype(int)]
        samples.extend(new.tolist())
        guess = path
        duration_guess = path.end_time() - path.start_time()
        reason = f"dense re-check found {int((~free).sum())} colliding samples after {round_ + 1} rounds"
    return None, reason


# ----------------------------------------------------------------------------------------------------
# RRT-Connect fallback
# ----------------------------------------------------------------------------------------------------


def rrt_connect(world: CollisionWorld, q0: np.ndarray, q1: np.ndarray, params: TrajOptParams) -> np.ndarray | None:
    """RRT-Connect in the arm's joint space with the checker's edge checks; returns waypoints (N,7) or None."""
    rng = np.random.default_rng(params.seed)
    lo, hi = world.joint_limits()
    checker = world.checker

    def edge_free(a, b):
        return checker.CheckEdgeCollisionFree(world.full_q(a), world.full_q(b))

    cap = params.rrt_max_nodes
    nodes = [np.empty((cap, world.dof)), np.empty((cap, world.dof))]
    parents = [np.full(cap, -1, int), np.full(cap, -1, int)]
    count = [1, 1]
    nodes[0][0], nodes[1][0] = q0, q1
    t_end = time.perf_counter() + params.rrt_time_limit_s

    def extend(tree, target):
        """Steps tree ``tree`` from its nearest node towards target; returns (new index or None, reached)."""
        if count[tree] >= cap:
            return None, False
        arr = nodes[tree][:count[tree]]
        i = int(np.argmin(np.sum((arr - target) ** 2, axis=1)))
        d = target - arr[i]
        dist = np.linalg.norm(d)
        reached = dist <= params.rrt_step
        q_new = target if reached else arr[i] + d * (params.rrt_step / dist)
        if not edge_free(arr[i], q_new):
            return None, False
        k = count[tree]
        nodes[tree][k], parents[tree][k] = q_new, i
        count[tree] += 1
        return k, reached

    def trace(tree, i):
        out = []
        while i != -1:
            out.append(nodes[tree][i].copy())
            i = parents[tree][i]
        return out

    a, b = 0, 1
    while time.perf_counter() < t_end and count[0] + count[1] < 2 * cap:
        target = rng.uniform(lo, hi) if rng.random() > 0.1 else nodes[b][0].copy()
        i_new, _ = extend(a, target)
        if i_new is not None:
            q_new = nodes[a][i_new].copy()
            # Connect: grow the other tree towards q_new until blocked or reached.
            while True:
                j, reached = extend(b, q_new)
                if j is None:
                    break
                if reached:
                    pa, pb = trace(a, i_new), trace(b, j)
                    path = pa[::-1] + pb[1:] if a == 0 else pb[::-1] + pa[1:]
                    return np.asarray(path)
        a, b = b, a
    return None


def _rrt_seed(world: CollisionWorld, chain: list[np.ndarray], params: TrajOptParams) -> np.ndarray | None:
    """RRT-Connect + shortcut through the chain of configurations, with edge checks every
    ``params.rrt_edge_step`` (coarse: the result is a seed; the final path is checked densely)."""
    checker = world.checker
    fine = checker.edge_step_size()
    checker.set_edge_step_size(params.rrt_edge_step)
    # Search with the optimiser's clearance as padding when the chain's ends allow it, so that the seed
    # already satisfies the minimum-distance constraints.
    pad = params.min_distance if params.rrt_padding is None else params.rrt_padding
    if pad > 0:
        checker.SetPaddingAllRobotEnvironmentPairs(pad)
        if not all(checker.CheckConfigCollisionFree(world.full_q(q)) for q in chain):
            checker.SetPaddingAllRobotEnvironmentPairs(world.params.env_padding)
    try:
        segments = []
        for a, b in zip(chain[:-1], chain[1:]):
            seg = rrt_connect(world, a, b, params)
            if seg is None:
                return None
            seg = shortcut(world, seg, params)
            segments.append(seg if not segments else seg[1:])
        return np.vstack(segments)
    finally:
        checker.set_edge_step_size(fine)
        checker.SetPaddingAllRobotEnvironmentPairs(world.params.env_padding)


def shortcut(world: CollisionWorld, Q: np.ndarray, params: TrajOptParams) -> np.ndarray:
    """Greedy shortcutting of a collision-free polyline (N,7): from each kept node, jump to the farthest
    later node whose straight edge is free (at most ``shortcut_iterations`` edge checks in all)."""
    Q = [np.asarray(q) for q in Q]
    out = [Q[0]]
    i, budget = 0, params.shortcut_iterations
    while i < len(Q) - 1:
        nxt = i + 1  # the polyline's own edge is free
        for j in range(len(Q) - 1, i + 1, -1):
            if budget <= 0:
                break
            budget -= 1
            if world.checker.CheckEdgeCollisionFree(world.full_q(Q[i]), world.full_q(Q[j])):
                nxt = j
                break
        j = nxt
        out.append(Q[j])
        i = j
    return np.asarray(out)


# ----------------------------------------------------------------------------------------------------
# Timing
# ----------------------------------------------------------------------------------------------------


class TimedPath:
    """q(t) = path(s(t)) of a Toppra parametrisation, with s clipped to the path's own interval.

    Toppra's s(t) can overshoot the path's end by round-off (more so after it "failed to find the maximum path
    acceleration" at a knot), and Drake's PiecewisePolynomial aborts the whole process when evaluated outside
    its breaks (PrepareTable OOD seed 1 took an evaluation down with it); pydrake's PathParameterizedTrajectory
    passes s through unclipped. Only what the planner reads is offered: start/end time and vector_values."""

    def __init__(self, path, s_traj):
        self.path, self.s_traj = path, s_traj
        self._lo, self._hi = path.start_time(), path.end_time()

    def start_time(self) -> float:
        return self.s_traj.start_time()

    def end_time(self) -> float:
        return self.s_traj.end_time()

    def vector_values(self, ts) -> np.ndarray:
        ts = np.clip(np.asarray(ts, float), self.start_time(), self.end_time())
        s = np.clip(np.asarray(self.s_traj.vector_values(ts), float).reshape(-1), self._lo, self._hi)
        return self.path.vector_values(s)


def time_path_toppra(world: CollisionWorld, path, params: TrajOptParams) -> TimedPath | None:
    """Time-optimal parametrisation of a smooth path under velocity and acceleration limits (Drake Toppra);
    None when Toppra fails or its timing is not finite and increasing."""
    _, _, v_hi, a_hi = _limits(world, params)
    grid = Toppra.CalcGridPoints(path, CalcGridPointsOptions())
    toppra = Toppra(path, world.plant, grid)
    toppra.AddJointVelocityLimit(-v_hi, v_hi)
    toppra.AddJointAccelerationLimit(-a_hi, a_hi)
    s_traj = toppra.SolvePathParameterization()
    if s_traj is None:
        return None
    t0, t1 = s_traj.start_time(), s_traj.end_time()
    if not (np.isfinite(t0) and np.isfinite(t1) and t1 > t0):
        return None
    s = np.asarray(s_traj.vector_values(np.linspace(t0, t1, 64)), float).reshape(-1)
    if not np.all(np.isfinite(s)):
        return None
    return TimedPath(path, s_traj)


def time_waypoints_smooth(world: CollisionWorld, Q_full: np.ndarray, params: TrajOptParams, step: float
                          ) -> tuple[np.ndarray, np.ndarray] | None:
    """A smooth timing through the waypoints (K, nq): a shape-preserving cubic (no overshoot between
    waypoints, zero velocity at both ends) timed by Toppra, without stopping at every waypoint. Dense
    samples (t (N,), q (N,nq)), or None when there are fewer than 3 distinct waypoints or Toppra fails."""
    Q = np.asarray(Q_full, float)
    keep = np.concatenate([[True], np.max(np.abs(np.diff(Q, axis=0)), axis=1) > 1e-9])
    Q = Q[keep]
    if len(Q) < 3:
        return None
    breaks = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(Q, axis=0), axis=1))])
    path = PiecewisePolynomial.CubicShapePreserving(breaks / breaks[-1], Q.T, zero_end_point_derivatives=True)
    traj = time_path_toppra(world, path, params)
    if traj is None:
        return None
    # Not stopping at the waypoints must not take longer than stopping at each: Toppra's profile can stall
    # to ~0 speed at a point of the path (PrepareTable OOD seed 0 timed a 1.5 rad box placement at 2.7e6 s),
    # which is a failure of this timing, not a plan.
    rest_to_rest = time_polyline(world, Q, params, np.inf)[0][-1]
    if traj.end_time() - traj.start_time() > 1.5 * rest_to_rest + 0.5:
        return None
    return dense_samples_trajectory(traj, step)


def time_polyline(world: CollisionWorld, Q_full: np.ndarray, params: TrajOptParams, step: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Rest-to-rest trapezoidal timing of each straight segment; returns dense (t (N,), q (N,nq))."""
    _, _, v_hi, a_hi = _limits(world, params)
    ts, qs = [0.0], [Q_full[0]]
    t_base = 0.0
    for a, b in zip(Q_full[:-1], Q_full[1:]):
        d = b - a
        L = 1.0  # path parameter u in [0,1]
        moving = np.abs(d) > 1e-12
        if not moving.any():
            continue
        v = np.min(v_hi[moving] / np.abs(d[moving]))
        acc = np.min(a_hi[moving] / np.abs(d[moving]))
        t_acc = v / acc
        if acc * t_acc ** 2 >= L:  # triangular profile
            t_acc = np.sqrt(L / acc)
            v = acc * t_acc
            t_tot = 2 * t_acc
        else:
            t_tot = 2 * t_acc + (L - acc * t_acc ** 2) / v
        n = max(2, int(np.ceil(np.max(np.abs(d)) / step)) + 1)
        # Sample uniformly in u (so joint steps ≤ step), then map u -> t.
        u = np.linspace(0.0, 1.0, n)[1:]
        u_acc = 0.5 * acc * t_acc ** 2
        t_u = np.where(u <= u_acc, np.sqrt(2 * u / acc),
                       np.where(u >= 1 - u_acc, t_tot - np.sqrt(np.maximum(2 * (1 - u) / acc, 0.0)),
                                t_acc + (u - u_acc) / v))
        ts.extend((t_base + t_u).tolist())
        qs.extend(list(a + u[:, None] * d))
        t_base += t_tot
    return np.asarray(ts), np.asarray(qs)


# ----------------------------------------------------------------------------------------------------
# The planner
# ----------------------------------------------------------------------------------------------------


def _validate(world: CollisionWorld, q: np.ndarray, name: str, phase: str) -> tuple[np.ndarray, str | None]:
    q = np.asarray(q, float).reshape(-1)
    if q.shape != (world.dof,) or not np.all(np.isfinite(q)):
        raise H2AError(f"{name} must be {world.dof} finite joint values, got {q.tolist()}")
    lo, hi = world.joint_limits()
    if np.any(q < lo - 1e-9) or np.any(q > hi + 1e-9):
        j = int(np.argmax(np.maximum(lo - q, q - hi)))
        joint = f"panda_joint{j + 1}" if getattr(world, "kind", "panda") == "panda" else world.handles.joint_names[j]
        return q, f"{name} violates the limits of {joint} ({q[j]:.3f} not in [{lo[j]:.3f}, {hi[j]:.3f}])"
    if not world.collision_free(q):
        return q, f"{name} is in collision: {world.collision_report(q)}"
    return q, None


def plan_free_motion(world: CollisionWorld, q_start: np.ndarray, q_goal: np.ndarray,
                     params: TrajOptParams | None = None, *, waypoints: list[np.ndarray] | None = None,
                     phase: str = "free") -> FreeMotionResult:
    """Plans and times a collision-free motion from q_start to q_goal (7 arm joints each), through the
    optional interaction ``waypoints`` (arm configurations, in order). See the module docstring."""
    params = params or TrajOptParams()
    timings: dict = {}
    t_all = time.perf_counter()
    q0, why = _validate(world, q_start, "start configuration", phase)
    if why:
        return _failure(why, "start", timings, phase)
    q1, why = _validate(world, q_goal, "goal configuration", phase)
    if why:
        return _failure(why, "goal", timings, phase)
    wps = []
    for k, w in enumerate(waypoints or []):
        qw, why = _validate(world, w, f"waypoint {k}", phase)
        if why:
            return _failure(why, f"waypoint {k}", timings, phase)
        wps.append(qw)
    chain = [q0] + wps + [q1]
    q0f, q1f = world.full_q(q0), world.full_q(q1)
    wps_full = [world.full_q(w) for w in wps]

    # 1. The straight line (through the waypoints).
    t = time.perf_counter()
    line = world.full_q(np.asarray(chain))
    straight_free = all(world.checker.CheckEdgeCollisionFree(a, b) for a, b in zip(line[:-1], line[1:]))
    timings["straight_check"] = time.perf_counter() - t
    path, method, reason, polyline = None, "", "", None
    if straight_free and not wps:
        polyline, method = line, "straight"
    else:
        # 2. A collision-free seed from RRT-Connect (coarse edge checks), shortcut.
        t = time.perf_counter()
        seed_Q = _rrt_seed(world, chain, params)
        timings["rrt"] = time.perf_counter() - t
        # 3. The optimisation from that seed (or the straight line when RRT found nothing).
        guess = line if seed_Q is None else world.full_q(seed_Q)
        path, reason = _optimise(world, q0f, q1f, guess, params, wps_full, timings)
        method = "trajopt" if seed_Q is None else "trajopt(rrt seed)"
        if path is None and seed_Q is not None and not wps:
            # 4. The shortcut polyline itself, when it passes the fine edge checks.
            Qf = world.full_q(seed_Q)
            if all(world.checker.CheckEdgeCollisionFree(a, b) for a, b in zip(Qf[:-1], Qf[1:])):
                polyline, method = Qf, "rrt-connect polyline"
        if path is None and polyline is None:
            rrt = "RRT-Connect found no path" if seed_Q is None else "the RRT-Connect seed failed the fine check"
            return _failure(f"no collision-free path: {reason}; {rrt} within {params.rrt_time_limit_s:g} s",
                            "min_distance", timings, phase)
    # 2. Timing and the final dense check of the timed samples.
    t = time.perf_counter()
    traj = None
    if path is not None:
        traj = time_path_toppra(world, path, params)
        if traj is None:
            return _failure("Toppra found no time parametrisation of the path", "timing", timings, phase)
        ts, Q = dense_samples_trajectory(traj, params.dense_step)
    else:
        ts, Q = time_polyline(world, polyline, params, params.dense_step)
    timings["timing"] = time.perf_counter() - t
    t = time.perf_counter()
    free = check_dense(world, Q)
    timings["final_check"] = time.perf_counter() - t
    if not free.all():
        i = int(np.argmin(free))
        return _failure(f"timed trajectory collides at t={ts[i]:.3f} s: {world.collision_report(world.arm_q(Q[i]))}",
                        "min_distance", timings, phase)
    t = time.perf_counter()
    dmin = path_min_distance(world, Q)
    timings["clearance"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_all
    return FreeMotionResult(True, "ok", ts, world.arm_q(Q), traj, dmin, method, timings, phase, "")
