"""Assembly Γ: a sampled composition of interaction segments -> robot configurations (paper §4.1).

A composition has one segment per interaction phase of the skeleton, each sampled for M particles over
H waypoints:

- agent–object (hand E on object A): ``X_rel = X_AE(h)``, used as sampled: ``X_WE(h) = X_WA · X_AE(h)``;
- object–object (tool A on target B): ``X_rel = X_BA(h)``, with the grasp ``X_AE`` taken from the last
  waypoint of the preceding agent–object segment on A: ``X_WE(h) = X_WB · X_BA(h) · X_AE``.

Object poses ``X_WO`` come from perception. IK runs per waypoint in batch over the particles
(damped least squares on the planning plant's chain, :func:`~h2a_drake.planning.kinematics.ik_dls`), each
waypoint warm-started from the previous one along the segment, within the joint limits. Between segments
(and from the current configuration to the first) are free-space connections, planned later by
:func:`~h2a_drake.planning.trajopt.plan_free_motion` for the chosen particle; here they are the pairs of
configurations they must join.

Shapes: M particles, H waypoints, poses (…,4,4) homogeneous, configurations (…,n): the robot's chain
(the Panda 7, TIAGo 11).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.math import RigidTransform

from h2a_drake.errors import H2AError
from h2a_drake.planning.kinematics import BatchedKinematics, ik_dls

AGENT_OBJECT = "agent_object"
OBJECT_OBJECT = "object_object"


@dc.dataclass
class Segment:
    """One sampled interaction segment.

    ``kind``: ``"agent_object"`` (``X_rel`` = X_AE(h), hand in ``tool``) or ``"object_object"``
    (``X_rel`` = X_BA(h), ``tool`` in ``target``); ``X_rel`` (M,H,4,4).
    """

    name: str
    kind: str
    tool: str
    X_rel: np.ndarray
    target: str | None = None

    def __post_init__(self):
        kind = getattr(self.kind, "value", self.kind)
        if kind not in (AGENT_OBJECT, OBJECT_OBJECT):
            raise H2AError(f"segment {self.name!r}: kind must be {AGENT_OBJECT} or {OBJECT_OBJECT}, got {self.kind!r}")
        self.kind = kind
        X = np.asarray(self.X_rel, float)
        if X.ndim != 4 or X.shape[-2:] != (4, 4):
            raise H2AError(f"segment {self.name!r}: X_rel must be (M,H,4,4), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise H2AError(f"segment {self.name!r}: X_rel has NaN or infinite values")
        self.X_rel = X
        if kind == OBJECT_OBJECT and not self.target:
            raise H2AError(f"segment {self.name!r}: an object-object segment needs a target")


@dc.dataclass
class AssemblyParams:
    first_iterations: int = 80  # DLS iterations at a segment's first waypoint
    step_iterations: int = 12  # at each later waypoint (warm-started)
    damping: float = 0.05


@dc.dataclass
class Assembly:
    """Γ's output for M particles."""

    segments: list[Segment]
    X_WE: list[np.ndarray]  # per segment (M,H,4,4)
    q: list[np.ndarray]  # per segment (M,H,7)
    residual: list[np.ndarray]  # per segment (M,H): |dp| + 0.1 m·angle
    grasps: dict  # tool -> (M,4,4) X_AE used by its object–object segments
    connections: list[tuple[np.ndarray, np.ndarray]]  # free motions: (q_from (M,7), q_to (M,7))
    q_start: np.ndarray  # (7,)

    @property
    def num_particles(self) -> int:
        return self.q[0].shape[0]

    def particle(self, m: int) -> dict:
        """Particle m's configurations per segment, for planning its free-space connections."""
        return {"q_start": self.q_start, "segments": [q[m] for q in self.q]}


def _as_h(X) -> np.ndarray:
    return X.GetAsMatrix4() if isinstance(X, RigidTransform) else np.asarray(X, float)


def tool_cloud_motion(assembly: "Assembly", index: int, X_W_cloud: dict) -> np.ndarray:
    """(M,H,4,4): for object–object segment ``index``, the rigid motion taking its tool's observed cloud to where
    it is at each waypoint, X_WA(h) · X_WA(observed)⁻¹ with X_WA(h) = X_WE(h) · X_AE⁻¹ (its last waypoint: where
    the segment leaves the tool, e.g. the bowl placed on the plate)."""
    seg = assembly.segments[index]
    X_WA = assembly.X_WE[index] @ np.linalg.inv(assembly.grasps[seg.tool])[:, None]
    return X_WA @ np.linalg.inv(_as_h(X_W_cloud[seg.tool]))


#: How near its final pose (m, the farthest of its cloud's bounding-box corners) a tool must be, from some
#: waypoint to the end, for those waypoints to count as settling on the target (see :func:`settling_tail`).
SETTLE_DISTANCE = 0.02


def settling_tail(T_tool: np.ndarray, points: np.ndarray | None, distance: float = SETTLE_DISTANCE,
                  min_waypoints: int = 2) -> np.ndarray:
    """(M,H) bool: the waypoints of an object–object segment where its tool settles on the target.

    ``T_tool`` (M,H,4,4) is :func:`tool_cloud_motion`; ``points`` the tool's observed cloud (its bounding
    box's corners are what is measured; None: the frame origin). The tail runs back from the last waypoint
    for as long as every corner stays within ``distance`` of where it ends, and covers at least the last
    ``min_waypoints``. There the tool is meant to touch its target (the handle lowered onto the branch, the
    box into the bowl, the bowl onto the plate) and the hand holding it comes close too; before it, the tool
    is on its way and contact is a collision. A fixed count of waypoints said where a hang lowered its
    handle onto the branch no better than where a box had been over the bowl for six waypoints."""
    T = np.asarray(T_tool, float)
    M, H = T.shape[:2]
    if points is None or len(points) == 0:
        corners = np.zeros((1, 3))
    else:
        P = np.asarray(points, float).reshape(-1, 3)
        lo, hi = P.min(axis=0), P.max(axis=0)
        corners = np.array([[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)])
    c = corners @ np.swapaxes(T[..., :3, :3], -1, -2) + T[..., None, :3, 3]  # (M,H,8,3)
    near = np.linalg.norm(c - c[:, -1:], axis=-1).max(axis=-1) <= distance  # (M,H)
    tail = np.flip(np.cumprod(np.flip(near, axis=1), axis=1), axis=1).astype(bool)  # near from h to the end
    return tail | last_waypoints(M, H, min_waypoints)


def last_waypoints(M: int, H: int, n: int) -> np.ndarray:
    """(M,H) bool: the last ``n`` of H waypoints, for each of M particles (the shortest settling tail)."""
    return np.repeat((np.arange(H) >= H - int(n))[None], M, axis=0)


#: A tool whose final pose comes this near its target's cloud (m) ends on it (see :func:`settling_tails`).
REST_CONTACT = 0.01


def settling_tails(assembly: "Assembly", X_W_cloud: dict, clouds: dict | None, distance: float = SETTLE_DISTANCE,
                   min_waypoints: int = 2, contact: float = REST_CONTACT) -> dict:
    """{segment index: (M,H) bool :func:`settling_tail`} for every object–object segment of an assembly
    (``clouds``: the observed object clouds, by name; a tool without one is measured at its frame origin).

    Only a particle whose tool ends on its target (some point of the tool's cloud within ``contact`` of the
    target's at the last waypoint, the target where earlier segments left it) settles over the whole tail;
    one that ends clear of it (a cup held tilted over the bowl) keeps the last ``min_waypoints`` only: it is
    not meant to touch the target anywhere. Without the target's cloud, the distance tail."""
    from scipy.spatial import cKDTree

    clouds = clouds or {}
    out, moved = {}, {}
    for index, seg in enumerate(assembly.segments):
        if seg.kind != OBJECT_OBJECT or seg.tool not in X_W_cloud:
            continue
        T = tool_cloud_motion(assembly, index, X_W_cloud)
        P, Q = clouds.get(seg.tool), clouds.get(seg.target)
        tail = settling_tail(T, P, distance, min_waypoints)
        if P is not None and Q is not None and len(P) and len(Q):
            P = np.asarray(P, float).reshape(-1, 3)
            P = P[np.linspace(0, len(P) - 1, min(len(P), 256)).round().astype(int)]
            T_end = T[:, -1]
            if seg.target in moved:  # the target's observed frame
                T_end = np.linalg.inv(moved[seg.target]) @ T_end
            ends = P @ np.swapaxes(T_end[:, :3, :3], -1, -2) + T_end[:, None, :3, 3]  # (M,N,3)
            d, _ = cKDTree(np.asarray(Q, float).reshape(-1, 3)).query(ends.reshape(-1, 3),
                                                                       distance_upper_bound=contact)
            on_target = np.isfinite(d).reshape(len(T_end), -1).any(axis=1)
            tail = np.where(on_target[:, None], tail, last_waypoints(*tail.shape, min_waypoints))
        out[index] = tail
        moved[seg.tool] = T[:, -1]
    return out


def segment_targets(segments: list[Segment], X_WO: dict) -> tuple[list[np.ndarray], dict]:
    """The TCP targets X_WE (M,H,4,4) of every segment, and the grasps used (tool -> (M,4,4)).

    An object an object–object segment moves stays where the segment leaves it: a later segment on it (as
    tool or target) uses that pose, X_WA = X_WB · X_BA(H), per particle (PrepareTable's box goes into the
    bowl where the bowl was placed on the plate, not where perception saw it)."""
    grasps: dict = {}
    poses = {k: _as_h(v) for k, v in X_WO.items()}  # (4,4), or (M,4,4) once moved
    out = []

    def per_particle(X):  # broadcastable against (M,H,4,4)
        return X[None, None] if X.ndim == 2 else X[:, None]

    for seg in segments:
        if seg.tool not in poses:
            raise H2AError(f"segment {seg.name!r}: no pose for object {seg.tool!r} (have {sorted(X_WO)})")
        if seg.kind == AGENT_OBJECT:
            X = per_particle(poses[seg.tool]) @ seg.X_rel
            grasps[seg.tool] = seg.X_rel[:, -1]
        else:
            if seg.target not in poses:
                raise H2AError(f"segment {seg.name!r}: no pose for target {seg.target!r} (have {sorted(X_WO)})")
            if seg.tool not in grasps:
                raise H2AError(f"segment {seg.name!r}: no preceding agent-object segment grasps {seg.tool!r}")
            X_WB = per_particle(poses[seg.target])
            X = X_WB @ seg.X_rel @ grasps[seg.tool][:, None]
            poses[seg.tool] = (X_WB @ seg.X_rel[:, -1:])[:, 0]
        out.append(X)
    return out, grasps


def assemble(segments: list[Segment], X_WO: dict, kin: BatchedKinematics, q_start: np.ndarray,
             params: AssemblyParams | None = None) -> Assembly:
    """Γ: IK along every segment for all particles (see the module docstring)."""
    params = params or AssemblyParams()
    if not segments:
        raise H2AError("a composition needs at least one segment")
    M = segments[0].X_rel.shape[0]
    for seg in segments:
        if seg.X_rel.shape[0] != M:
            raise H2AError(f"segment {seg.name!r} has {seg.X_rel.shape[0]} particles, expected {M}")
    n = kin.num_joints
    q_start = np.asarray(q_start, float).reshape(-1)
    if q_start.shape != (n,):
        raise H2AError(f"q_start needs the robot's {n} joint values, got {q_start.size}")
    targets, grasps = segment_targets(segments, X_WO)
    q_prev = np.tile(q_start, (M, 1))
    qs, res, conns = [], [], []
    for seg, X in zip(segments, targets):
        H = X.shape[1]
        q_seg = np.empty((M, H, n))
        r_seg = np.empty((M, H))
        q_from = q_prev.copy()
        q = q_prev
        for h in range(H):
            iters = params.first_iterations if h == 0 else params.step_iterations
            q, r = ik_dls(kin, X[:, h], q, iterations=iters, damping=params.damping,
                          joint_weights=kin.joint_weights)
            q_seg[:, h], r_seg[:, h] = q, r
        conns.append((q_from, q_seg[:, 0].copy()))
        qs.append(q_seg)
        res.append(r_seg)
        q_prev = q_seg[:, -1]
    return Assembly(segments, targets, qs, res, grasps, conns, q_start)
