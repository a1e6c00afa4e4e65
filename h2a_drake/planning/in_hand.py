"""Where a held object sits in the hand, measured again before it is used (closed-loop in-hand pose).

The plan assumes the grasp it commanded: the tool rides in the TCP frame E exactly as the grasp waypoint put
it. A two-finger pinch does not hold that to the millimetre: HangMugTree's mug turned 5–8° (up to 1.2 cm at
the TCP) in the Panda's pinch between closing and the end of the carry, and a hang planned by the commanded
grasp then met the branch ~1 cm off. Here the cameras look at the held object once more and the rest of the
plan is re-aimed by what they see.

- :func:`estimate_held_pose`: the object's catalogue model, posed where the plan expects it (the perceived
  pose at the start, carried by the hand from the grasp waypoint to now), registered by point-to-plane ICP
  (open3d, Tukey-robust) against the cameras' cloud around it, after the robot's own points are filtered out;
- :func:`hand_displacement`: the measured pose against the expected one as the object's displacement in E,
  ``Δ_E = X_WE⁻¹ · X_WO_measured · X_WO_expected⁻¹ · X_WE`` (so ``X_EO_measured = Δ_E · X_EO_planned``);
- :func:`retarget`: the TCP poses that put the object where the plan put it, ``X_WE'(h) = X_WE(h) · Δ_E⁻¹``
  (``X_WE(h) · X_EO_planned = X_WE'(h) · X_EO_measured``).

numpy/open3d only; the LeafSystem is :class:`h2a_drake.systems.in_hand_correction.InHandCorrection`.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from h2a_drake.errors import H2AError


@dc.dataclass
class InHandParams:
    voxel: float = 0.004  # m, the observed cloud's grid
    #: Observed points farther than this from the expected model's surface are not the object (m).
    crop_distance: float = 0.04
    #: ICP correspondence distances, coarse to fine (m): the wide bowl turns up to ~20° in its rim pinch,
    #: its far rim 3–5 cm.
    icp_distances: tuple[float, ...] = (0.04, 0.02, 0.01, 0.006)
    icp_iterations: int = 30
    tukey_k: float = 0.005  # m, the robust kernel's scale at the finest stage (half the distance at coarser ones)
    #: Robot points: within this of the robot's spheres (at the measured configuration) they are dropped (m).
    self_filter_margin: float = 0.003
    #: The estimate is trusted only with at least this many observed points and this share of them within
    #: ``inlier_distance`` of the registered model, and a displacement no larger than the bounds below.
    min_points: int = 60
    inlier_distance: float = 0.004
    min_inlier_fraction: float = 0.6
    max_translation: float | None = 0.06  # m, of the object's origin (None: not bounded)
    max_rotation_deg: float = 30.0
    #: Bound on how much farther the hand's pinch point (the TCP, ``pivot``) lies from the object's surface
    #: in the measured pose than in the expected one, m (None: not bounded). A pinched tool swings about the
    #: pinch: its origin may move far (and a symmetric tool's twist is not measured, which moves the pinch
    #: round its rim), but the pinch stays on its surface.
    #: 4 cm: a mug that slid 2.1 cm along TIAGo's wide pads was still held (HangMugTree S1 seed 103); a bowl
    #: never lifted had the pinch 5.2 cm off it (PrepareTable S2 seed 101).
    max_pivot_gap: float | None = 0.04
    #: Turns (deg) about the pivot's x and y axes, each sign, tried as ICP starts besides the expected pose;
    #: the best fit wins. A wide bowl pinched by its rim swings 20–50° about the pinch as it is lifted,
    #: beyond what ICP from the expected pose converges to.
    swing_hypotheses_deg: tuple[float, ...] = ()


@dc.dataclass
class HeldPoseEstimate:
    ok: bool
    reason: str
    X_WO: np.ndarray  # (4,4) measured (the expected pose where not ok)
    X_WO_expected: np.ndarray  # (4,4)
    num_points: int
    inlier_fraction: float
    rms: float  # m, of the inliers
    #: The object fits the view well but not where the hand holds it (``max_pivot_gap``): it left the hand.
    lost: bool = False

    @property
    def correction(self) -> tuple[float, float]:
        """(translation m, rotation deg) of the measured pose against the expected one, in W."""
        D = self.X_WO @ np.linalg.inv(self.X_WO_expected)
        return float(np.linalg.norm(self.X_WO[:3, 3] - self.X_WO_expected[:3, 3])), rotation_deg(D[:3, :3])

    def to_json(self) -> dict:
        dp, dr = self.correction
        return {"ok": self.ok, "reason": self.reason, "lost": self.lost, "num_points": self.num_points,
                "inlier_fraction": round(self.inlier_fraction, 3), "rms_mm": round(1e3 * self.rms, 2),
                "correction_cm": round(100 * dp, 2), "correction_deg": round(dr, 2)}


def rotation_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def expected_pose(X_WO_seen: np.ndarray, X_WE_grasp: np.ndarray, X_WE_now: np.ndarray) -> np.ndarray:
    """Where the plan expects the object now: perceived at ``X_WO_seen`` when the hand closed at
    ``X_WE_grasp``, carried rigidly by the hand to ``X_WE_now``."""
    return np.asarray(X_WE_now) @ np.linalg.inv(X_WE_grasp) @ np.asarray(X_WO_seen)


def without_twist(X_WO: np.ndarray, X_WO_expected: np.ndarray, axis_O) -> np.ndarray:
    """``X_WO`` with its turn about the object's symmetry axis ``axis_O`` (unit, through the origin of O),
    relative to ``X_WO_expected``, taken out (swing–twist decomposition): nothing observes it."""
    a = np.asarray(axis_O, float)
    a = a / np.linalg.norm(a)
    X_rel = np.linalg.inv(X_WO_expected) @ X_WO  # the displacement in O
    R = X_rel[:3, :3]
    b = R @ a  # where the axis went: the swing takes a onto b by the shortest turn
    v, c = np.cross(a, b), float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        swing = np.eye(3)
    else:
        K = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
        swing = np.eye(3) + K + K @ K / (1.0 + c)
    out = X_rel.copy()
    out[:3, :3] = swing
    return np.asarray(X_WO_expected) @ out


def swing_starts(X_WO_expected: np.ndarray, X_W_pivot: np.ndarray | None, angles_deg) -> list[np.ndarray]:
    """The expected pose, then the same turned by each of ``angles_deg`` (each sign) about the pivot frame's
    (4,4) x and y axes through its origin (where the hand holds the object)."""
    from h2a_drake.video.geometry import so3_exp

    X = np.asarray(X_WO_expected, float)
    out = [X]
    if X_W_pivot is None:
        return out
    P = np.asarray(X_W_pivot, float)
    for a in angles_deg:
        for axis in (0, 1):
            for sign in (1.0, -1.0):
                turn = np.eye(4)
                turn[:3, :3] = so3_exp((np.radians(sign * float(a)) * P[:3, axis])[None])[0]  # about W's axis
                turn[:3, 3] = P[:3, 3] - turn[:3, :3] @ P[:3, 3]
                out.append(turn @ X)
    return out


def estimate_held_pose(points_W: np.ndarray, model_points_O: np.ndarray, X_WO_expected: np.ndarray,
                       robot_spheres: tuple[np.ndarray, np.ndarray] | None = None,
                       params: InHandParams | None = None, symmetry_axis_O=None,
                       X_W_pivot: np.ndarray | None = None) -> HeldPoseEstimate:
    """Registers the object's model (``model_points_O``, its surface in its frame O) to the observed cloud
    ``points_W`` near ``X_WO_expected``; see the module docstring. ``robot_spheres`` (centres (S,3), radii
    (S,)) at the measured configuration: observed points inside them (plus the margin) are dropped first.
    ``symmetry_axis_O``: the axis of a rotationally symmetric object (a cup), about which the registration's
    turn is arbitrary and is taken out (:func:`without_twist`); the measured displacement keeps the rest.
    ``X_W_pivot`` (4,4): where the hand holds the object (the TCP frame), about which the params' swing
    hypotheses turn and from which ``max_pivot_gap`` is measured."""
    import open3d as o3d

    from h2a_drake.planning.perception import self_filter, voxel_downsample

    p = params or InHandParams()
    X_exp = np.asarray(X_WO_expected, float)
    M = np.asarray(model_points_O, float).reshape(-1, 3)
    P = np.asarray(points_W, float).reshape(-1, 3)
    if not np.all(np.isfinite(X_exp)) or len(M) < 3:
        raise H2AError("estimate_held_pose: needs a finite expected pose and a model of 3 or more points")

    def failed(reason: str, n: int = 0) -> HeldPoseEstimate:
        return HeldPoseEstimate(False, reason, X_exp.copy(), X_exp.copy(), n, 0.0, float("nan"))

    P = P[np.all(np.isfinite(P), axis=1)]
    starts = swing_starts(X_exp, X_W_pivot, p.swing_hypotheses_deg)
    # Only the neighbourhood of the object where it may be: one sphere around its model's bounding spheres at
    # the starts, grown by the crop distance (the distance to the starts' models below keeps only what is near
    # one of them; a sphere per start would need an (N, starts) array over the cameras' whole cloud).
    c_O = M.mean(axis=0)
    centres = np.array([X[:3, :3] @ c_O + X[:3, 3] for X in starts])
    centre = centres.mean(axis=0)
    radius = np.linalg.norm(M - c_O, axis=1).max() + p.crop_distance + np.linalg.norm(centres - centre, axis=1).max()
    P = P[np.linalg.norm(P - centre, axis=1) <= radius]
    P, _ = voxel_downsample(P, p.voxel)
    if robot_spheres is not None and len(P):
        P = P[self_filter(P, robot_spheres[0], robot_spheres[1], p.self_filter_margin)]
    from scipy.spatial import cKDTree

    model_W = np.vstack([M @ X[:3, :3].T + X[:3, 3] for X in starts])
    d, _ = cKDTree(model_W).query(P) if len(P) else (np.zeros(0), None)
    P = P[d <= p.crop_distance]
    if len(P) < p.min_points:
        return failed(f"{len(P)} observed points near the held object (need {p.min_points})", len(P))
    target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(M))
    target.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.01, max_nn=30))
    source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    reg = o3d.pipelines.registration
    tree_M = cKDTree(M)

    def register(X_start):
        T = np.linalg.inv(X_start)  # W -> O
        for dist in p.icp_distances:
            r = reg.registration_icp(source, target, dist, T,
                                     reg.TransformationEstimationPointToPlane(
                                         reg.TukeyLoss(k=max(p.tukey_k, 0.5 * dist))),
                                     reg.ICPConvergenceCriteria(max_iteration=p.icp_iterations))
            T = np.asarray(r.transformation)
        X_WO = np.linalg.inv(T)
        if symmetry_axis_O is not None:
            X_WO = without_twist(X_WO, X_exp, symmetry_axis_O)
            T = np.linalg.inv(X_WO)
        d, _ = tree_M.query(P @ T[:3, :3].T + T[:3, 3])
        return X_WO, d

    # The best fit of the starts (the larger share within the inlier distance; the expected start first).
    fits = [register(X) for X in starts]
    X_WO, d = max(fits, key=lambda f: float((f[1] <= p.inlier_distance).mean()))
    inl = d <= p.inlier_distance
    frac = float(inl.mean())
    rms = float(np.sqrt(np.mean(d[inl] ** 2))) if inl.any() else float("nan")
    est = HeldPoseEstimate(True, "ok", X_WO, X_exp.copy(), len(P), frac, rms)
    dp, dr = est.correction
    gap = 0.0
    if X_W_pivot is not None:
        o_W = np.asarray(X_W_pivot, float)[:3, 3]
        o_meas, o_exp = ((o_W - X[:3, 3]) @ X[:3, :3] for X in (X_WO, X_exp))  # the pinch in O
        gap = float(tree_M.query(o_meas)[0] - tree_M.query(o_exp)[0])
    if frac < p.min_inlier_fraction:
        est.ok, est.reason = False, f"only {100 * frac:.0f} % of {len(P)} points fit the model within " \
                                    f"{1e3 * p.inlier_distance:.0f} mm"
    elif p.max_pivot_gap is not None and gap > p.max_pivot_gap:
        est.ok, est.lost = False, True
        est.reason = f"it is not in the hand: the hand's pinch is {100 * gap:.1f} cm farther off it than planned"
    elif (p.max_translation is not None and dp > p.max_translation) or dr > p.max_rotation_deg:
        est.ok, est.reason = False, f"implausible correction {100 * dp:.1f} cm / {dr:.1f} deg"
    if not est.ok:
        est.X_WO = X_exp.copy()
    return est


def hand_displacement(X_WE_now: np.ndarray, X_WO_measured: np.ndarray, X_WO_expected: np.ndarray) -> np.ndarray:
    """Δ_E (4,4): the object's displacement in the hand, expressed in E (module docstring)."""
    X_WE = np.asarray(X_WE_now, float)
    return np.linalg.inv(X_WE) @ np.asarray(X_WO_measured) @ np.linalg.inv(X_WO_expected) @ X_WE


def swing_envelope(points_E: np.ndarray, delta_E: np.ndarray, extra_deg: float) -> np.ndarray:
    """A held tool's cloud (N,3) in E displaced by ``delta_E``, together with the same turned ``extra_deg``
    further about the displacement's own axis through E's origin (the pinch): (2N,3), or (N,3) where there
    is no turn or no extra. A tool swung in a pinch as it was lifted swings further when carried (PrepareTable
    S2's wide bowl: 23° at the look after the lift, 30° in the carry; 29° and 45° in another trial)."""
    from h2a_drake.video.geometry import so3_exp, so3_log

    D = np.asarray(delta_E, float)
    P = np.asarray(points_E, float).reshape(-1, 3) @ D[:3, :3].T + D[:3, 3]
    w = so3_log(D[:3, :3][None])[0]
    angle = float(np.linalg.norm(w))
    if extra_deg <= 0.0 or angle < 1e-6:
        return P
    R = so3_exp((w / angle * np.radians(extra_deg))[None])[0]
    return np.vstack([P, P @ R.T])


def retarget(X_WE: np.ndarray, delta_E: np.ndarray) -> np.ndarray:
    """(…,4,4) TCP poses that put the displaced object where ``X_WE`` put the planned one."""
    return np.asarray(X_WE, float) @ np.linalg.inv(delta_E)
