"""The soft score S of assembled particles (paper §4.2): lower is better, every term reported.

Terms, each (M,) and ≥ 0, combined as ``S = Σ_k w_k · term_k`` with the weights of :class:`ScoreParams`:

- ``ik``: mean IK residual over the waypoints, in units of ``ik_scale`` (|dp| + 0.1 m·angle);
- ``collision``: mean over waypoints of the hinge ``max(0, safe_distance − clearance)/safe_distance``, where
  clearance is the robot spheres' distance to the cloud (the object a segment touches on purpose left out:
  the grasped object; an object–object segment's target is the tool's to touch, never the hand's or the
  arm's, so it stays in, with the smaller ``target_safe_distance`` (a pouring hand works just above the
  bowl's rim), but where the tool settles on it and the hand holding it comes close (the segment's settling
  tail, :func:`h2a_drake.planning.assembly.settling_tail`; without tails, the last ``settle_waypoints``);
  the tool's own path into it is the overlap term's, see
  :func:`h2a_drake.steering.compose.tool_target_overlap`). While the hand holds a tool its finger spheres
  stand where they close on it (``held_widths``), not open: TIAGo's wide gripper, open 14 cm, closes to
  7.8 cm on the mug, and a branch that passed between the open fingers met the closed one (HangMugTree S1
  seed 101, session 15);
- ``joint_limit``: mean hinge of each joint's distance to its nearer limit below ``limit_margin`` (a fraction
  of the joint's range);
- ``connection``: fraction of the samples along the straight joint-space connections (current → first
  segment, segment → next) that the spheres find in collision: a cheap proxy of motion-planning
  feasibility (the chosen particle's connections are planned and verified by Drake afterwards);
- ``self_collision`` (when a robot-alone check is given): fraction of the waypoints checked (every
  ``self_stride``-th of each segment and its last) where Drake finds the robot in collision with itself (TIAGo's
  arm folded into its torso). The spheres cannot say it: they over-cover the geometry, and pairs of them on
  bodies Drake lets touch overlapped in 37 % of 3,000 random TIAGo configurations Drake found collision-free
  (session 15); Drake's own check on the robot alone is exact, at ~0.1 ms a configuration.

``log_potential = −S`` is what a particle filter weights with.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from h2a_drake.planning.assembly import AGENT_OBJECT, SETTLE_DISTANCE, Assembly, last_waypoints, tool_cloud_motion
from h2a_drake.planning.distance_field import RobotSpheres, SceneClearance
from h2a_drake.planning.kinematics import BatchedKinematics


#: See :attr:`ScoreParams.settle_waypoints` (the overlap term and the trajectory optimiser use the same).
SETTLE_WAYPOINTS = 2


@dc.dataclass
class ScoreParams:
    w_ik: float = 1.0
    w_collision: float = 1.0
    w_joint_limit: float = 0.3
    w_connection: float = 1.0
    ik_scale: float = 0.01  # m
    safe_distance: float = 0.02  # m
    target_safe_distance: float = 0.005  # m: the hand and arm from an object–object segment's target
    limit_margin: float = 0.05  # fraction of each joint's range
    connection_samples: int = 12
    w_self: float = 1.0
    #: The self-collision term checks every ``self_stride``-th waypoint of each segment, and its last.
    self_stride: int = 4
    #: Where an object–object segment's tool settles on its target (the bowl on the plate, the handle on the
    #: branch) the hand may come close to the target: the waypoints from which the tool stays within
    #: ``settle_distance`` of its final pose, and at least the last ``settle_waypoints``.
    settle_waypoints: int = SETTLE_WAYPOINTS
    settle_distance: float = SETTLE_DISTANCE

    def weights(self) -> dict:
        return {"ik": self.w_ik, "collision": self.w_collision, "joint_limit": self.w_joint_limit,
                "connection": self.w_connection, "self_collision": self.w_self}


@dc.dataclass
class Scores:
    total: np.ndarray  # (M,)
    terms: dict  # name -> (M,)
    weights: dict

    @property
    def log_potential(self) -> np.ndarray:
        return -self.total

    def particle_report(self, m: int) -> dict:
        """Particle m's terms and total, e.g. for the Meshcat view or a failure reason."""
        return {"total": float(self.total[m]), **{k: float(v[m]) for k, v in self.terms.items()}}

    def worst_term(self, m: int) -> str:
        return max(self.terms, key=lambda k: self.weights[k] * self.terms[k][m])


def _clearance(kin: BatchedKinematics, spheres: RobotSpheres, scene: SceneClearance, q: np.ndarray,
               exclude: tuple[str, ...], width: np.ndarray | None = None, moved: dict | None = None) -> np.ndarray:
    """(N,7) -> (N,) smallest sphere clearance (distance to the cloud minus radius); ``width`` (N,): the
    fingers' opening in each configuration (None: the spheres' own); ``moved``: {object: (N,4,4)} where
    earlier segments left objects (:meth:`SceneClearance.__call__`)."""
    c = spheres.centres(kin.link_poses(q), width)
    d = scene(c, exclude, moved) - spheres.r[None]
    return d.min(axis=1)


def _per_waypoint(moved: dict | None, H: int) -> dict | None:
    """{object: (M,4,4)} -> {object: (M·H,4,4)}, one motion per configuration of an (M,H) block."""
    return {k: np.repeat(np.asarray(v, float), H, axis=0) for k, v in moved.items()} if moved else None


def objects_moved_before(assembly: Assembly, X_W_cloud: dict) -> list[dict]:
    """Per segment, {object: (M,4,4)}: the objects that earlier object–object segments placed, each as the motion
    of its observed cloud to where that segment's last waypoint left it (for :func:`score`'s ``moved``)."""
    out, placed = [], {}
    for index, seg in enumerate(assembly.segments):
        out.append(dict(placed))
        if seg.kind != AGENT_OBJECT:
            placed[seg.tool] = tool_cloud_motion(assembly, index, X_W_cloud)[:, -1]
    return out


def self_collision(assembly: Assembly, self_free, stride: int) -> np.ndarray:
    """(M,) fraction of the checked waypoints (every ``stride``-th of each segment, and its last) at which
    ``self_free`` ((N, n) configurations -> (N,) bool, e.g. :meth:`CollisionWorld.collision_free` of the robot
    alone) finds the robot in collision."""
    if stride < 1:
        raise ValueError(f"self_stride must be >= 1, got {stride}")
    M = assembly.num_particles
    picked = []
    for q in assembly.q:
        H = q.shape[1]
        picked.append(q[:, np.unique(np.r_[0:H:stride, H - 1])])
    Q = np.concatenate(picked, axis=1)  # (M, K, n)
    free = np.asarray(self_free(Q.reshape(-1, Q.shape[-1])), bool).reshape(M, -1)
    return 1.0 - free.mean(axis=1)


def score(assembly: Assembly, kin: BatchedKinematics, spheres: RobotSpheres, scene: SceneClearance,
          params: ScoreParams | None = None, tails: dict | None = None, self_free=None,
          held_widths: dict | None = None, moved: list | None = None) -> Scores:
    """S for every particle of an assembly (see the module docstring). ``tails``: {segment index: (M,H) bool}
    settling tails (:func:`h2a_drake.planning.assembly.settling_tails`); a segment without one settles over its
    last ``settle_waypoints``. ``self_free``: Drake's collision check of the robot alone ((N, n) -> (N,) bool),
    for the self-collision term (None: no such term). ``held_widths``: {tool: (M,) m} the fingers' opening
    on each particle's grasp of the tool (:func:`h2a_drake.planning.phases.held_finger_widths`): the
    segments that carry it (and the connections into them) place the finger spheres there rather than at
    the spheres' open width, as the trajectory optimiser's world does. ``moved``: per segment, {object: (M,4,4)}
    the motions that took the objects earlier segments placed from where perception saw them (PrepareTable's
    bowl, on the plate when the hand reaches for the box and puts it in): that segment, and the connection into
    it, are checked against those objects where each particle left them (:func:`objects_moved_before`)."""
    params = params or ScoreParams()
    M = assembly.num_particles
    # IK residual.
    res = np.concatenate(assembly.residual, axis=1)  # (M, ΣH)
    ik = res.mean(axis=1) / params.ik_scale
    # Collision margin per segment, with the intended contacts left out.
    coll = []
    held: str | None = None
    excl_conn = []
    width_conn = []
    for index, (seg, q) in enumerate(zip(assembly.segments, assembly.q)):
        excl_conn.append((held,) if held else ())
        H = q.shape[1]
        # An object–object segment's hand holds its tool: the fingers closed on it, not open.
        w = held_widths.get(seg.tool) if held_widths and seg.kind != AGENT_OBJECT else None
        width_conn.append(w)
        exclude = (seg.tool,) if seg.kind == AGENT_OBJECT else (seg.tool, seg.target)
        here = moved[index] if moved else None
        d = _clearance(kin, spheres, scene, q.reshape(-1, kin.num_joints), exclude,
                       None if w is None else np.repeat(w, H), _per_waypoint(here, H)).reshape(M, H)
        c = np.maximum(0.0, params.safe_distance - d) / params.safe_distance
        if seg.kind != AGENT_OBJECT:  # an object–object target too, before the tool settles on it
            before = ~(tails[index] if tails and index in tails else last_waypoints(M, H, params.settle_waypoints))
            k = int(before.sum(axis=1).max())  # the tail is a suffix: the waypoints before it, a prefix
            if k:
                d_t = _clearance(kin, spheres, scene, q[:, :k].reshape(-1, kin.num_joints), (seg.tool,),
                                 None if w is None else np.repeat(w, k), _per_waypoint(here, k)).reshape(M, k)
                c[:, :k] = np.where(before[:, :k], np.maximum(c[:, :k], np.maximum(
                    0.0, params.target_safe_distance - d_t) / params.target_safe_distance), c[:, :k])
        coll.append(c)
        if seg.kind == AGENT_OBJECT:
            held = seg.tool
    collision = np.concatenate(coll, axis=1).mean(axis=1)
    # Joint-limit margin.
    q_all = np.concatenate(assembly.q, axis=1)  # (M, ΣH, 7)
    span = kin.upper - kin.lower
    margin = np.minimum(q_all - kin.lower, kin.upper - q_all) / span
    joint_limit = (np.maximum(0.0, params.limit_margin - margin) / params.limit_margin).mean(axis=(1, 2))
    # Straight connections.
    s = np.linspace(0.0, 1.0, params.connection_samples)
    conn_hits = []
    for index, ((qa, qb), exclude, w) in enumerate(zip(assembly.connections, excl_conn, width_conn)):
        Q = qa[:, None] + s[None, :, None] * (qb - qa)[:, None]  # (M,K,7): the connection into segment index
        d = _clearance(kin, spheres, scene, Q.reshape(-1, kin.num_joints), tuple(e for e in exclude if e),
                       None if w is None else np.repeat(w, len(s)),
                       _per_waypoint(moved[index] if moved else None, len(s))).reshape(M, -1)
        conn_hits.append((d < 0.0).mean(axis=1))
    connection = np.mean(conn_hits, axis=0) if conn_hits else np.zeros(M)
    terms = {"ik": ik, "collision": collision, "joint_limit": joint_limit, "connection": connection}
    if self_free is not None:
        terms["self_collision"] = self_collision(assembly, self_free, params.self_stride)
    w = {k: v for k, v in params.weights().items() if k in terms}
    total = sum(w[k] * terms[k] for k in terms)
    return Scores(total, terms, w)
