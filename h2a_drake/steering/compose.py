"""Composition of a task skeleton's interaction phases from diffusion priors, scored by Γ and S.

This binds the pieces together for one plan: the priors (one per interaction phase, conditioned on the
observed object clouds and encoded once), Γ (:func:`h2a_drake.planning.assembly.assemble`) and S
(:func:`h2a_drake.planning.score.score`), and runs either steering (Alg. 3) or the rejection baseline.

Frames. The agent–object prior's τ^e is X_AE in the object's *body* frame (its catalogue frame: bottom
centre, +z up), as the simulated grasps were recorded. The object–object prior's X_BA(h) relates *cloud
frames*: origin at the observed cloud's centroid in x, y and its bottom in z, axes parallel to the world's
(the convention of the video stage, :func:`h2a_drake.video.fitting.object_frame_from_points`). At test time both are known for each
object (the body pose from perception's model fit, the cloud frame from its points), so the grasp is
re-expressed in the tool's cloud frame before Γ: X_AcE = X_AcA · X_AE.
"""

from __future__ import annotations

import dataclasses as dc
import functools
import time

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from h2a_drake.errors import H2AError
from h2a_drake.planning.assembly import (AGENT_OBJECT, OBJECT_OBJECT, Assembly, AssemblyParams, Segment, assemble,
                                        last_waypoints, settling_tails, tool_cloud_motion)
from h2a_drake.planning.score import SETTLE_WAYPOINTS, ScoreParams, Scores, objects_moved_before, score
from h2a_drake.steering.smc import SteeringParams, rejection_sample, steer


class BoundPrior:
    """A :class:`~h2a_drake.priors.model.TrajectoryPrior` with its conditioning encoded once, as the
    :class:`~h2a_drake.steering.smc.SegmentPrior` steering drives (step index T−1 … 0)."""

    def __init__(self, prior, cond: dict, seed: int = 0):
        self.prior = prior
        self.features = prior.encode(cond, torch.Generator().manual_seed(seed))
        self._timesteps = list(prior.timesteps)  # descending
        self.num_steps = len(self._timesteps)

    def _t(self, step: int) -> int:
        return self._timesteps[self.num_steps - 1 - step]

    def sample_noise(self, num: int, generator: torch.Generator) -> torch.Tensor:
        return self.prior.sample_prior_noise(num, generator)

    def denoise(self, x_t, step):
        return self.prior.denoise(x_t, self._t(step), self.features)

    def reverse_step(self, x_t, step, eps, generator):
        return self.prior.reverse_step(x_t, self._t(step), eps, generator)

    def decode(self, x0):
        return self.prior.decode(x0)


@dc.dataclass
class InteractionPhase:
    """An interaction phase of the skeleton: ``kind`` agent_object (tool) or object_object (tool, target)."""

    name: str
    kind: str
    tool: str
    target: str | None = None
    #: agent_object only: what the hand keeps clear above the tool's opening (m; 0: nothing), see
    #: :func:`grasp_miss`; from :meth:`~h2a_drake.tasks.base.Task.opening_clearance`.
    opening_clearance: float = 0.0
    #: object_object only: the tool's opening that the target must pass through where the segment ends
    #: (:class:`~h2a_drake.tasks.base.Aperture`, in the tool's body frame; None: nothing), see
    #: :func:`aperture_miss`; from :meth:`~h2a_drake.tasks.base.Task.apertures`.
    aperture: object = None
    #: object_object only: the least tilt of the tool's opening from straight up (deg) that the segment must
    #: reach for the tool's contents to leave it (None: nothing), see :func:`pour_miss`; from
    #: :meth:`~h2a_drake.tasks.base.Task.pour_tilts`.
    pour_tilt_deg: float | None = None


@dc.dataclass
class CompositionProblem:
    """Everything Γ and S need for one plan, fixed while the particles denoise."""

    phases: list[InteractionPhase]
    priors: list[BoundPrior]
    X_W_body: dict  # object -> (4,4) body-frame pose (perception's model fit)
    X_W_cloud: dict  # object -> (4,4) cloud frame (centroid x, y; bottom z; world axes: fitting.CLOUD_FRAME)
    q_start: np.ndarray  # (7,)
    kin: object  # BatchedKinematics
    spheres: object  # RobotSpheres
    scene: object  # SceneClearance
    score_params: ScoreParams = dc.field(default_factory=ScoreParams)
    assembly_params: AssemblyParams = dc.field(default_factory=AssemblyParams)
    #: Object clouds in W (for the grasp term); None: no grasp term.
    object_clouds: dict | None = None
    grasp: "GraspTermParams" = dc.field(default_factory=lambda: GraspTermParams())
    overlap: "OverlapTermParams" = dc.field(default_factory=lambda: OverlapTermParams())
    aperture: "ApertureTermParams" = dc.field(default_factory=lambda: ApertureTermParams())
    pour: "PourTermParams" = dc.field(default_factory=lambda: PourTermParams())
    #: Called with (assembly, S) after every scoring of the particles (e.g. to draw them as they denoise).
    observer: object = None
    #: Drake's collision check of the robot alone, (N, n) configurations -> (N,) bool collision-free, for S's
    #: self-collision term (None: no such term).
    self_free: object = None
    #: The :class:`~h2a_drake.planning.score.Scores` of the last :meth:`scorer` call (its terms per particle).
    last_scores: object = dc.field(default=None, init=False, repr=False)

    def __post_init__(self):
        if len(self.phases) != len(self.priors):
            raise H2AError(f"{len(self.phases)} interaction phases but {len(self.priors)} priors")
        for ph in self.phases:
            for name in (ph.tool, ph.target):
                if name is not None and name not in self.X_W_cloud:
                    raise H2AError(f"phase {ph.name!r} needs object {name!r}, which perception did not find")

    def segments(self, x0s) -> tuple[list[Segment], list]:
        """Decoded priors' samples -> Γ segments (in cloud frames) and the per-phase hand widths."""
        return self._segments(x0s)[:2]

    def _segments(self, x0s) -> tuple[list[Segment], list, dict]:
        """... and {phase name: :class:`Snap`} for the segments :func:`aperture_snap` moved."""
        segments, widths, snaps = [], [], {}
        moved = set()  # objects an earlier segment moved: their observed points are not where they end up
        for ph, prior, x0 in zip(self.phases, self.priors, x0s):
            out = prior.decode(x0)
            poses = np.asarray(out.poses, float)
            X_AcA = np.linalg.inv(self.X_W_cloud[ph.tool]) @ self.X_W_body[ph.tool]
            if ph.kind == AGENT_OBJECT:
                poses = X_AcA[None, None] @ poses
                P = self.object_clouds.get(ph.tool) if self.object_clouds else None
                if _palm_backoff(self.grasp) > 0 and P is not None and len(P):
                    # The shift is a length along each grasp's approach: the same in W, where the cloud is.
                    shift = palm_clearance_shift(self.X_W_cloud[ph.tool] @ poses[:, -1], P, self.grasp)
                    poses = poses.copy()
                    poses[..., :3, 3] -= shift[:, None, None] * poses[:, -1, None, :3, 2]
            elif ph.aperture is not None and self.object_clouds and ph.target not in moved:
                Q = self.object_clouds.get(ph.target, np.zeros((0, 3)))
                poses, snaps[ph.name] = aperture_snap(poses, Q, self.X_W_cloud[ph.target], X_AcA, ph.aperture,
                                                      self.aperture)
                if self.aperture.insert_waypoints > 0:
                    poses, _ = aperture_insertion(poses, Q, self.X_W_cloud[ph.target], X_AcA, ph.aperture,
                                                  self.aperture)
            if ph.kind == OBJECT_OBJECT:
                moved.add(ph.tool)
            segments.append(Segment(ph.name, ph.kind, ph.tool, poses, ph.target))
            widths.append(None if out.width is None else np.asarray(out.width, float))
        return segments, widths, snaps

    def held_widths(self, assembly: Assembly) -> dict | None:
        """{tool: (M,) m}: how far apart the fingers close on each particle's grasp of each tool (the tool's
        observed cloud in the grasp's TCP frame, :func:`h2a_drake.planning.phases.held_finger_widths`); None
        without object clouds or spheres that know how the fingers open."""
        from h2a_drake.planning.phases import held_finger_widths

        if not self.object_clouds or getattr(self.spheres, "open_L", None) is None:
            return None
        out = {}
        for seg, X in zip(assembly.segments, assembly.X_WE):
            P = self.object_clouds.get(seg.tool)
            if seg.kind != AGENT_OBJECT or P is None or not len(P):
                continue
            R, p = X[:, -1, :3, :3], X[:, -1, :3, 3]  # (M,3,3), (M,3): the grasp
            P_E = np.matmul(np.asarray(P, float), R) - np.matmul(p[:, None], R)  # (M,N,3)
            open_width = self.spheres.width if self.grasp.open_width is None else float(self.grasp.open_width)
            out[seg.tool] = held_finger_widths(P_E, open_width, self.grasp.hand)
        return out

    def evaluate(self, x0s) -> tuple[Assembly, Scores]:
        segments, _, snaps = self._segments(x0s)
        assembly = assemble(segments, self.X_W_cloud, self.kin, self.q_start, self.assembly_params)
        sp = self.score_params
        tails = settling_tails(assembly, self.X_W_cloud, self.object_clouds, sp.settle_distance, sp.settle_waypoints)
        moved = objects_moved_before(assembly, self.X_W_cloud) if self.object_clouds else None
        scores = score(assembly, self.kin, self.spheres, self.scene, sp, tails, self.self_free,
                       self.held_widths(assembly), moved)
        if self.object_clouds:
            miss = grasp_miss(assembly, self.object_clouds, self.grasp,
                              {ph.name: ph.opening_clearance for ph in self.phases if ph.opening_clearance > 0.0})
            scores.terms["grasp"] = miss
            scores.weights["grasp"] = self.grasp.weight
            scores.total = scores.total + self.grasp.weight * miss
            if any(ph.kind == OBJECT_OBJECT for ph in self.phases):
                overlap = tool_target_overlap(assembly, self.object_clouds, self.X_W_cloud, self.overlap, tails)
                scores.terms["overlap"] = overlap
                scores.weights["overlap"] = self.overlap.weight
                scores.total = scores.total + self.overlap.weight * overlap
            apertures = {ph.name: ph.aperture for ph in self.phases if ph.aperture is not None}
            if apertures:
                miss = aperture_miss(assembly, self.object_clouds, self.X_W_cloud, self.X_W_body, apertures,
                                     self.aperture)
                scores.terms["aperture"] = miss
                scores.weights["aperture"] = self.aperture.weight
                scores.total = scores.total + self.aperture.weight * miss
                if snaps:  # how far the snap moved the hang, and how much room its branch has in the hole
                    p = self.aperture
                    length = np.mean([v.length for v in snaps.values()], axis=0)
                    short = np.mean([np.clip(1.0 - v.clearance / p.clearance_wanted, 0.0, 1.0)
                                     for v in snaps.values()], axis=0)  # 1 where nothing passes (miss says so)
                    for key, value, weight in (("aperture_snap", length / max(p.snap_radius, 1e-9), p.snap_weight),
                                               ("aperture_clearance", short, p.clearance_weight)):
                        scores.terms[key] = value
                        scores.weights[key] = weight
                        scores.total = scores.total + weight * value
        pours = {ph.name: ph.pour_tilt_deg for ph in self.phases if ph.pour_tilt_deg is not None}
        if pours:
            miss = pour_miss(assembly, self.X_W_cloud, pours, self.pour)
            scores.terms["pour"] = miss
            scores.weights["pour"] = self.pour.weight
            scores.total = scores.total + self.pour.weight * miss
        return assembly, scores

    def scorer(self, x0s) -> np.ndarray:
        """Steering's S (higher is better): minus the weighted cost of the assembled trajectory (its terms kept
        in ``last_scores`` until the next call)."""
        assembly, scores = self.evaluate(x0s)
        self.last_scores = scores
        if self.observer is not None:
            self.observer(assembly, -scores.total)
        return -scores.total


@dc.dataclass
class GraspTermParams:
    """The grasp term of S: would the hand's pads squeeze the tool stably, and reach it without hitting it?

    It is judged on the tool's observed cloud, in the TCP frame E of each pose of the agent–object segment as
    assembled (the approach; the last pose is the grasp), with the geometry of the hand ``hand``
    (:class:`~h2a_drake.grasping.hands.Hand`: its pads, its finger boxes and its palm; the fingers close along
    y_E from ``open_width``):

    - hold: each pad has object points in its patch (|x_E| < pad_x, z_E within the pad, between the open
      pad faces), on both sides, so that both pads squeeze it (the term halves with every
      ``points_for_hold`` points on the emptier side);
    - contact: where each finger first touches the object as it closes: the outermost point of its
      footprint (|x_E| < finger_x, the pad's z range). The outermost point of every ``envelope_cell``
      (x_E, z_E) cell within ``contact_band`` of it (out to ``fit_margin`` beside the finger) gives the
      object's profile s·y_E there, fitted by a parabola in x_E (and a line in z_E). A curved surface
      (curvature beyond ``curved_lo`` … ``curved_hi``: a cup's or a mug's wall, a box's edge) held across
      its body (the pads' first contacts more than ``across_lo`` … ``across_hi`` apart, not a thin wall
      pinched) must have its apex, the line the pad settles on, within ``apex_ok`` … ``apex_bad`` of the
      pad's half width from its centre (a pad off a cylinder's apex touches it with one edge only, and the
      squeeze works the object out sideways). Where the pad touches, the surface must face it within the
      friction cone: slope |∇ s·y| under ``slope_ok`` … ``slope_bad`` (a pad on a box's face at 45°
      squeezes the box out);
    - blocked: object points inside the palm (its exact capsule for the Franka hand: its face is 2.3 cm
      behind the TCP) or the open fingers at any pose of the approach: the hand would push the object, or
      hit a rim, before closing.
    """

    weight: float = 1.0
    hand: str = "panda"
    open_width: float | None = None  # m; None: the hand's max_width
    points_for_hold: float = 4.0
    contact_band: float = 0.003  # m: profile points within this of the first contact
    fit_margin: float = 0.005  # m beyond the finger's sides where the profile is fitted too
    envelope_cell: float = 0.003  # m: the profile keeps the outermost point of each cell (x_E, z_E)
    min_contact_points: int = 5  # fewer in the band: the profile is not fitted (no contact penalty)
    curved_lo: float = 6.0  # 1/m: profile curvature -2c (a cylinder of radius r: 1/r) ramps the apex test in
    curved_hi: float = 12.0
    across_lo: float = 0.015  # m: contact widths from thin-wall pinches (no apex test) to whole objects
    across_hi: float = 0.025
    apex_ok: float = 0.6  # fraction of pad_x
    apex_bad: float = 1.15
    slope_ok: float = 0.35  # tan of the surface's angle to the pad at the contact (μ = 0.5: 0.5)
    slope_bad: float = 0.7
    #: Γ backs each grasp off along its approach, up to this far (m; 0: never; None: the hand's
    #: :attr:`~h2a_drake.grasping.hands.Hand.palm_backoff`, 2 cm for the Panda hand, 0 for the wide gripper), until
    #: the palm clears the tool's points by ``palm_margin`` (:func:`palm_clearance_shift`): the grasp prior knows
    #: the heights of the bowls it was trained on, and on the deep bowl (8 cm, PrepareTable OOD) put the TCP
    #: 2.4–3.4 cm under the rim, the palm in it, in 63 of 64 samples.
    palm_backoff: float | None = None
    palm_backoff_step: float = 0.0025
    palm_margin: float = 0.003
    palm_points: int = 600  # the tool's points the palm is tested against (every k-th)


def _palm_backoff(params: GraspTermParams) -> float:
    return _grasp_hand(params.hand).palm_backoff if params.palm_backoff is None else float(params.palm_backoff)


def palm_clearance_shift(X_grasp: np.ndarray, P: np.ndarray, params: GraspTermParams) -> np.ndarray:
    """(M,) m: how far to back each grasp (M,4,4) off along its approach axis (−z_E) so that the palm clears the
    tool's points P (N,3, the grasps' frame) by ``params.palm_margin``: the least multiple of
    ``palm_backoff_step`` up to the back-off allowed (``palm_backoff``, or the hand's) that does; 0 where the palm is clear already or no such shift
    clears it (S then judges the grasp as it is)."""
    hand = _grasp_hand(params.hand)
    P = np.asarray(P, float)
    P = P[::max(1, int(np.ceil(len(P) / max(params.palm_points, 1))))]
    R, p = X_grasp[:, :3, :3], X_grasp[:, :3, 3]
    P_E = np.matmul(P[None], R) - np.matmul(p[:, None], R)  # (M,N,3)
    steps = np.arange(0.0, _palm_backoff(params) + 1e-9, params.palm_backoff_step)
    # Backing the hand off by s along −z_E puts every point s further along +z_E.
    moved = P_E[:, None] + steps[None, :, None, None] * np.array([0.0, 0.0, 1.0])  # (M,S,N,3)
    clear = ~hand.palm_contains(moved, params.palm_margin).any(axis=-1)  # (M,S)
    first = np.argmax(clear, axis=1)
    return np.where(clear.any(axis=1), steps[first], 0.0)


@functools.lru_cache(maxsize=8)
def _grasp_hand(name: str):
    from h2a_drake.grasping.hands import get_hand

    return get_hand(name)


def _ramp(v: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return np.clip((v - lo) / (hi - lo), 0.0, 1.0)


def finger_first_contacts(P_E: np.ndarray, hand, open_width: float) -> dict:
    """``{+1 | -1: (M,)}``: for tool points P_E (M,N,3) in E, the outermost point s·y_E of each finger's footprint
    (|x_E| < finger_x, the pad's z range, between the open pad faces), where its pad touches first as it closes
    (−inf: nothing there). Their sum is the width the hand closes to (a thin wall pinched: a few mm; a whole
    mug: its diameter)."""
    g = hand.geometry
    x, y, z = P_E[..., 0], P_E[..., 1], P_E[..., 2]
    in_z = (z > g.pad_z[0]) & (z < g.pad_z[1])
    first = {}
    for side in (1, -1):
        sy = side * y
        foot = in_z & (sy > 0.0) & (sy < 0.5 * open_width) & (np.abs(x) < g.finger_x)
        first[side] = np.where(foot, sy, -np.inf).max(axis=1)
    return first


def contact_width(P_E: np.ndarray, hand, open_width: float) -> np.ndarray:
    """(M,) the width the hand closes to on tool points P_E (M,N,3) in E (an empty side counts 0)."""
    first = finger_first_contacts(P_E, hand, open_width)
    return np.clip(np.maximum(first[1], 0.0) + np.maximum(first[-1], 0.0), 0.0, open_width)


def grasp_contact_sides(P_E: np.ndarray, hand, open_width: float, params: GraspTermParams) -> dict:
    """The hold and contact parts of :class:`GraspTermParams` per pad, for tool points P_E (M,N,3) in E at
    the grasp: ``{+1 | -1: {"n_pad", "apex", "slope", "curvature", "fitted", "off"}}`` of (M,) arrays (the
    left pad at +y_E, the right one at −y_E; apex and slope where the fitted profile says the pad touches,
    off in [0, 1] the contact's penalty)."""
    g = hand.geometry
    x, y, z = P_E[..., 0], P_E[..., 1], P_E[..., 2]
    half_open = 0.5 * open_width
    in_z = (z > g.pad_z[0]) & (z < g.pad_z[1])
    half_z = 0.5 * (g.pad_z[1] - g.pad_z[0])
    u = x / g.finger_x  # scaled for the fit's conditioning
    v = (z - 0.5 * (g.pad_z[0] + g.pad_z[1])) / half_z
    phi = np.stack([np.ones_like(u), u, u * u, v, u * v], axis=-1)  # (M,N,5)
    n_x = int(np.ceil(2.0 * (g.finger_x + params.fit_margin) / params.envelope_cell))
    n_z = int(np.ceil((g.pad_z[1] - g.pad_z[0]) / params.envelope_cell))
    first = finger_first_contacts(P_E, hand, open_width)
    # A pinched thin wall is squeezed at one place from both sides; only an object held across its body
    # must be held on its apex.
    across = _ramp(first[1] + first[-1], params.across_lo, params.across_hi)
    out = {}
    for side in (1, -1):
        sy = side * y
        between = in_z & (sy > 0.0) & (sy < half_open)
        n_pad = (between & (np.abs(x) < g.pad_x)).sum(axis=1)
        first_side = first[side]
        # The profile: the outermost point of every (x, z) cell (an upper envelope: not the inner wall of a
        # mug seen through its opening, a voxel or two further in), fitted a little beyond the finger so that
        # an apex near its edge is seen whole.
        reach = g.finger_x + params.fit_margin
        window = between & (np.abs(x) < reach)
        cell = (np.clip(((x + reach) / params.envelope_cell).astype(int), 0, n_x - 1) * n_z
                + np.clip(((z - g.pad_z[0]) / params.envelope_cell).astype(int), 0, n_z - 1))
        envelope = np.full((P_E.shape[0], n_x * n_z), -np.inf)
        m_idx, n_idx = np.nonzero(window)
        np.maximum.at(envelope, (m_idx, cell[m_idx, n_idx]), sy[m_idx, n_idx])
        outer = window & (sy >= np.take_along_axis(envelope, cell, axis=1))
        # s·y ≈ a + b x + c x² + e z + f x z (z from the pad's centre): the z terms take up a pad tilted
        # against the surface along z_E and an apex line slanted across the pad (a hand pitched against a
        # cylinder's axis), so that b, c give the apex at the pad's centre height. Fitted on the envelope
        # near the first contact; where that band is too narrow in x to fit and the object is held across its
        # body (a surface steeply slanted to the pad: a finger landing on a cylinder's flank, the worst
        # case), on the whole envelope of the window.
        def fit(w):
            A = np.swapaxes(phi * w[..., None], 1, 2) @ phi + 1e-9 * np.eye(5)
            coef = np.linalg.solve(A, np.swapaxes((w * sy)[:, None, :] @ phi, 1, 2))[..., 0]
            count = A[:, 0, 0]
            mean_u = A[:, 0, 1] / np.maximum(count, 1.0)
            ok = (count >= params.min_contact_points) & (A[:, 1, 1] / np.maximum(count, 1.0) - mean_u ** 2 > 0.05)
            return coef, ok

        coef, fitted = fit((outer & (sy > first_side[:, None] - params.contact_band)).astype(float))
        refit = ~fitted & (across > 0.0)
        if refit.any():
            coef_all, fitted_all = fit(outer.astype(float))
            coef = np.where(refit[:, None], coef_all, coef)
            fitted = fitted | (refit & fitted_all)
        b, c, e = coef[:, 1] / g.finger_x, coef[:, 2] / g.finger_x ** 2, coef[:, 3] / half_z
        with np.errstate(divide="ignore", invalid="ignore"):
            apex = np.where(c < 0.0, -b / (2.0 * c), np.inf)
        off_apex = across * _ramp(-2.0 * c, params.curved_lo, params.curved_hi) * \
            _ramp(np.abs(apex) / g.pad_x, params.apex_ok, params.apex_bad)
        # The pad's first contact: the fitted profile's highest point on the pad.
        x_c = np.where(c < 0.0, np.clip(np.nan_to_num(apex, posinf=g.pad_x), -g.pad_x, g.pad_x),
                       np.sign(b) * g.pad_x)
        slope = np.hypot(b + 2.0 * c * x_c, e)
        off = np.where(fitted, np.maximum(off_apex, _ramp(slope, params.slope_ok, params.slope_bad)), 0.0)
        out[side] = {"n_pad": n_pad, "apex": apex, "slope": slope, "curvature": -2.0 * c, "fitted": fitted,
                     "off": off}
    return out


def grasp_contact_quality(P_E: np.ndarray, hand, open_width: float, params: GraspTermParams) -> np.ndarray:
    """(M,) in [0, 1] for tool points P_E (M,N,3) in E at the grasp: 1 when both pads squeeze the object on
    centred, friction-cone contacts, → 0 when a pad closes on nothing, beside an apex or on a slanted face."""
    quality = np.ones(P_E.shape[0])
    for side in grasp_contact_sides(P_E, hand, open_width, params).values():
        quality = np.minimum(quality, (1.0 - 0.5 ** (side["n_pad"] / params.points_for_hold)) * (1.0 - side["off"]))
    return quality


#: The top of a tool's cloud taken as its rim, and the grid the space above its opening is sampled on.
OPENING_RIM_SLAB = 0.01  # m
OPENING_GRID = 0.005  # m across the opening
OPENING_STEP = 0.002  # m in height


def opening_column(P_W: np.ndarray, clearance: float) -> np.ndarray:
    """(K,3) points in W filling the space that a container's contents leave it by: a column on its opening,
    from the top of its cloud ``P_W`` (the tool upright, as it stands before the grasp) up to ``clearance``.

    The rim is the top ``OPENING_RIM_SLAB`` of the cloud; the opening is centred on the slab's xy bounding
    box (a partly seen ring biases its mean, not its extent) with the slab's 10th-percentile radius (the
    inner wall) shrunk by one grid cell. Heights run from half an ``OPENING_STEP`` to below ``clearance``,
    measured from the cloud's top voxel."""
    P_W = np.asarray(P_W, float)
    if clearance <= 0.0 or len(P_W) < 8:
        return np.zeros((0, 3))
    top = P_W[:, 2].max()
    rim = P_W[P_W[:, 2] > top - OPENING_RIM_SLAB, :2]
    centre = 0.5 * (rim.min(axis=0) + rim.max(axis=0))
    radius = np.percentile(np.linalg.norm(rim - centre, axis=1), 10) - OPENING_GRID
    if radius <= 0.0:
        return np.zeros((0, 3))
    g = np.arange(-radius, radius + 1e-9, OPENING_GRID)
    gx, gy = np.meshgrid(g, g, indexing="ij")
    disk = np.c_[gx.ravel(), gy.ravel()]
    disk = centre + disk[np.linalg.norm(disk, axis=1) <= radius]
    heights = top + np.arange(0.5 * OPENING_STEP, clearance, OPENING_STEP)
    return np.c_[np.repeat(disk, len(heights), axis=0), np.tile(heights, len(disk))]


def grasp_miss(assembly: Assembly, object_clouds: dict, params: GraspTermParams,
               opening_clearance: dict | None = None) -> np.ndarray:
    """(M,) in [0, 1]: 1 when the hand would close on nothing, off the object's apex, or hit it on the way,
    → 0 for a centred squeeze reached cleanly (see :class:`GraspTermParams`).

    ``opening_clearance`` (segment name → m): where a task needs the tool's opening free (a cup that is to
    pour), the hand at the grasp must also stay out of :func:`opening_column` of that height (a Franka palm
    1 cm above a cup's rim keeps 1.4 cm spheres in it); each column point inside the hand counts like a
    point in the palm."""
    hand = _grasp_hand(params.hand)
    open_width = hand.max_width if params.open_width is None else float(params.open_width)
    M = assembly.num_particles
    miss = np.zeros(M)
    n = 0
    for seg, X in zip(assembly.segments, assembly.X_WE):
        if seg.kind != AGENT_OBJECT or seg.tool not in object_clouds:
            continue
        P = np.asarray(object_clouds[seg.tool], float)
        if not len(P):
            continue
        # The achieved TCP poses would be better; the targets differ from them by the IK residual, which S
        # already penalises.
        # The approach: every other pose of the segment (≤ 1 cm apart), and the grasp itself.
        H = X.shape[1]
        X = X[:, sorted(set(range(H - 1, -1, -2)))]
        R, p = X[..., :3, :3], X[..., :3, 3]  # (M,H',3,3), (M,H',3)
        P_E = np.matmul(P, R) - np.matmul(p[:, :, None], R)  # (M,H',N,3): R^T (P − p) as rows
        hold = 1.0 - grasp_contact_quality(P_E[:, -1], hand, open_width, params)
        inside = hand.palm_contains(P_E) | hand.fingers_contain(P_E, open_width)
        n_blocked = inside.any(axis=1).sum(axis=1)
        clearance = opening_clearance.get(seg.name, 0.0) if opening_clearance else 0.0
        column = opening_column(P, clearance)
        if len(column):
            C_E = np.matmul(column, R[:, -1]) - np.matmul(p[:, -1, None], R[:, -1])  # (M,K,3) at the grasp
            n_blocked = n_blocked + (hand.palm_contains(C_E) | hand.fingers_contain(C_E, open_width)).sum(axis=1)
        blocked = 1.0 - 0.5 ** (n_blocked / params.points_for_hold)
        miss += np.maximum(hold, blocked)
        n += 1
    return miss / max(n, 1)


def object_object_motions(assembly: Assembly, X_W_cloud: dict):
    """Yields (index, segment, T_tool, T_target) for each object–object segment in order: T_tool (M,H,4,4)
    takes the tool's observed cloud to where it is at each waypoint (:func:`~h2a_drake.planning.assembly.
    tool_cloud_motion`), T_target (M,4,4) the target's observed cloud to where an earlier segment left it
    (None: it has not moved; PrepareTable's box goes into the bowl the segment before placed)."""
    moved: dict = {}
    for index, seg in enumerate(assembly.segments):
        if seg.kind != OBJECT_OBJECT:
            continue
        T_tool = tool_cloud_motion(assembly, index, X_W_cloud)
        yield index, seg, T_tool, moved.get(seg.target)
        moved[seg.tool] = T_tool[:, -1]


@dc.dataclass
class PourTermParams:
    """The pour term of S: does an object–object segment tilt its tool far enough for the contents to leave it?

    The tool's opening faces straight up as perception saw it (its cloud frame's +z); the segment's steepest
    tilt of that axis from W's +z short of the task's least tilt costs ``(least − steepest) / ramp_deg``, at most
    1. PourInBowl S1 seed 102 (session 10) poured at 81–85° and the spheres stayed in the cup: the prior's
    sample tilted less than any demonstration (92–123°) and nothing in S said so."""

    weight: float = 1.0
    ramp_deg: float = 10.0


def pour_miss(assembly: Assembly, X_W_cloud: dict, least_tilt_deg: dict, params: PourTermParams) -> np.ndarray:
    """(M,) in [0, 1], the mean over the object–object segments named in ``least_tilt_deg`` ({segment name:
    deg}) of how far the steepest tilt of the tool's opening falls short (:class:`PourTermParams`)."""
    miss = np.zeros(assembly.num_particles)
    n = 0
    for index, seg in enumerate(assembly.segments):
        need = least_tilt_deg.get(seg.name)
        if seg.kind != OBJECT_OBJECT or need is None:
            continue
        T = tool_cloud_motion(assembly, index, X_W_cloud)  # (M,H,4,4); the opening's axis: T[..., :3, 2]
        steepest = np.degrees(np.arccos(np.clip(T[..., 2, 2], -1.0, 1.0))).max(axis=1)
        miss += np.clip((need - steepest) / params.ramp_deg, 0.0, 1.0)
        n += 1
    return miss / max(n, 1)


@dc.dataclass
class OverlapTermParams:
    """The tool–target overlap term of S: does the tool, moved along its object–object segment, pass through
    the target on the way?

    The robot's clearance term leaves tool and target out on purpose (they meet by design), so nothing else
    sees a mug handle swept through a branch on its way onto it, or a bowl dragged through the plate's rim.
    Judged on the observed clouds: the tool's cloud (at most ``max_tool_points`` of it, a fixed subset) is
    carried along X_WA(h) = X_WE(h)·X_AE⁻¹, and a tool point within ``touch`` of a target point (the target
    where earlier segments put it) is in contact. A waypoint's overlap is ``min(1, n_close /
    points_for_overlap)``; the term is the mean over the segment's waypoints before its settling tail, where the
    tool is meant to come to rest on or in the target (the bowl on the plate, the handle on the branch; see
    :func:`~h2a_drake.planning.assembly.settling_tail`; at least the last ``settle_waypoints``)."""

    weight: float = 2.0
    touch: float = 0.005  # m; the clouds' voxel is 5 mm
    points_for_overlap: float = 8.0
    settle_waypoints: int = SETTLE_WAYPOINTS
    max_tool_points: int = 128


def _fixed_subset(P: np.ndarray, n: int) -> np.ndarray:
    if len(P) <= n:
        return P
    return P[np.sort(np.random.default_rng(0).choice(len(P), n, replace=False))]


def tool_target_overlap(assembly: Assembly, object_clouds: dict, X_W_cloud: dict,
                        params: OverlapTermParams, tails: dict | None = None) -> np.ndarray:
    """(M,) in [0, 1]: the mean fraction of an object–object segment's waypoints (its settling tail left out:
    ``tails`` {segment index: (M,H) bool}, :func:`~h2a_drake.planning.assembly.settling_tails`; without one,
    the last ``settle_waypoints``) at which the tool's cloud runs into the target's (see
    :class:`OverlapTermParams`)."""
    from scipy.spatial import cKDTree

    M = assembly.num_particles
    total = np.zeros(M)
    n = 0
    for index, seg, T_tool, T_target in object_object_motions(assembly, X_W_cloud):
        H = T_tool.shape[1]
        before = ~(tails[index] if tails and index in tails else last_waypoints(M, H, params.settle_waypoints))
        k = int(before.sum(axis=1).max())  # the tail is a suffix, so the waypoints before it are a prefix
        P, Q = object_clouds.get(seg.tool), object_clouds.get(seg.target)
        if k and P is not None and Q is not None and len(P) and len(Q):
            P = _fixed_subset(np.asarray(P, float), params.max_tool_points)
            T = T_tool[:, :k]
            if T_target is not None:  # query in the target's observed frame
                T = np.linalg.inv(T_target)[:, None] @ T
            pts = P @ np.swapaxes(T[..., :3, :3], -1, -2) + T[..., None, :3, 3]  # (M,k,N,3)
            d, _ = cKDTree(np.asarray(Q, float)).query(pts.reshape(-1, 3), distance_upper_bound=params.touch)
            close = np.isfinite(d).reshape(M, k, -1).sum(axis=2)
            w = before[:, :k]
            per = np.minimum(1.0, close / params.points_for_overlap) * w
            total += per.sum(axis=1) / np.maximum(w.sum(axis=1), 1)
            n += 1
    return total / max(n, 1)


@dc.dataclass
class ApertureTermParams:
    """The aperture term of S: where an object–object segment ends, does the target pass through the tool's
    opening (a branch through a mug's handle)?

    The tool's catalogue model sits where perception fitted it (``X_W_body``), carried along the segment with
    its cloud; the target's observed points are read in the tool's body frame at the segment's last waypoint,
    and those in the task's :class:`~h2a_drake.tasks.base.Aperture` (n_in) and on its rim (n_rim, more than
    ``tolerance`` beyond the opening's edge: the target runs into the ring) counted. The miss is
    ``clip(1 − min(1, n_in / points_for_pass) + min(1, (n_rim + n_body) / points_for_pass), 0, 1)``, with n_body
    the points inside the tool's body (:meth:`~h2a_drake.tasks.base.Aperture.in_body`): a branch resting on the
    top of the handle's hole passes, one through the ring's tube, one beside it, or one through the hole and
    the mug's wall does not (HangMugTree S1 seed 101, session 10: the chosen hang threaded the handle 2.4 cm
    from the ring's centre, its branch 1.6 cm into the mug's body; the mug stopped on it and fell).

    Why: the object–object prior learns the threading from demos whose cloud frames lean ~1.5 cm towards
    the camera, against a hole that leaves ~0.7 cm of play on each side of a branch, and nothing else in S
    sees whether the handle is on the branch or beside it. Beyond the paper's Γ terms, like the grasp
    term; the task declares the opening (:meth:`~h2a_drake.tasks.base.Task.apertures`)."""

    weight: float = 1.0
    points_for_pass: float = 3.0
    tolerance: float = 0.003  # m beyond the opening's edge before a point counts as on the rim (5 mm cells)
    #: The snap (:func:`aperture_snap`, part of Γ): each particle's segment moves rigidly, in the opening's
    #: plane, up to ``snap_radius`` (m; 0: only judged, never moved) on a grid of ``snap_step``, to where
    #: its end passes with the most clearance less ``snap_length_cost`` per metre moved. S then costs the
    #: move (``snap_weight`` for the full radius: a shift the prior did not propose is trusted less than none)
    #: and a clearance short of ``clearance_wanted`` (``clearance_weight`` at none: a branch against the
    #: ring's edge).
    snap_radius: float = 0.03
    snap_step: float = 0.005
    snap_length_cost: float = 0.1
    snap_weight: float = 0.2
    clearance_wanted: float = 0.005
    clearance_weight: float = 0.3
    #: The way in (:func:`aperture_insertion`, part of Γ after the snap): the segment's last
    #: ``insert_waypoints`` (0: as the prior drew them) slide the tool straight onto its end along the line
    #: of the target's points through the opening (fitted to those within ``insert_fit_length`` of it), from
    #: beyond where they end (a gap of ``insert_gap``: a branch's tip) plus ``insert_margin``, after waypoints
    #: that lead there from beyond it; none where that is farther than ``insert_max``.
    insert_waypoints: int = 6
    insert_gap: float = 0.02
    insert_margin: float = 0.02
    insert_max: float = 0.15
    insert_fit_length: float = 0.06  # m either side of the opening of the points the line is fitted to


def aperture_miss(assembly: Assembly, object_clouds: dict, X_W_cloud: dict, X_W_body: dict, apertures: dict,
                  params: ApertureTermParams) -> np.ndarray:
    """(M,) in [0, 1], the mean over the object–object segments named in ``apertures`` ({segment name:
    Aperture}) of how far the target's cloud is from passing through the tool's opening at the segment's end
    (see :class:`ApertureTermParams`)."""
    M = assembly.num_particles
    total = np.zeros(M)
    n = 0
    for _, seg, T_tool, T_target in object_object_motions(assembly, X_W_cloud):
        aperture = apertures.get(seg.name)
        if aperture is not None:
            Q = object_clouds.get(seg.target)
            Q = np.zeros((0, 3)) if Q is None else np.asarray(Q, float).reshape(-1, 3)
            if T_target is not None:  # where an earlier segment left the target
                Q = Q @ np.swapaxes(T_target[:, :3, :3], -1, -2) + T_target[:, None, :3, 3]  # (M,N,3)
            else:
                Q = np.broadcast_to(Q, (M,) + Q.shape)
            X_WT_end = T_tool[:, -1] @ np.asarray(X_W_body[seg.tool], float)  # the tool's body at the end
            X_TW = np.linalg.inv(X_WT_end)
            P_T = Q @ np.swapaxes(X_TW[:, :3, :3], -1, -2) + X_TW[:, None, :3, 3]
            inside, rim = aperture.classify(P_T, params.tolerance)
            blocked = rim | aperture.in_body(P_T, params.tolerance)
            k = params.points_for_pass
            miss = 1.0 - np.minimum(1.0, inside.sum(axis=1) / k) + np.minimum(1.0, blocked.sum(axis=1) / k)
            total += np.clip(miss, 0.0, 1.0)
            n += 1
    return total / max(n, 1)


#: Where :func:`_kept` parks the points it pads with: far from any opening.
_FAR = 1.0e3


def _body_sphere(aperture) -> tuple[np.ndarray, float]:
    """Centre and radius of a sphere round the tool's body cylinder (radius 0: no body)."""
    h = 0.5 * aperture.body_height
    return np.array([0.0, 0.0, h]), float(np.hypot(aperture.body_radius, h)) if aperture.body_radius > 0 else 0.0


def _kept(keep: np.ndarray, *Ps: np.ndarray, dtype=np.float32) -> list[np.ndarray]:
    """(M,N) bool and (M,N,3) point arrays → (M,K,3) ``dtype`` each: each particle's kept points, K the most any
    particle keeps (at least 1), the rest padded with points at :data:`_FAR` (outside every test)."""
    slot = np.cumsum(keep, axis=1) - 1  # where each kept point goes
    K = max(int(slot[:, -1].max(initial=-1)) + 1, 1) if keep.shape[1] else 1
    rows, cols = np.nonzero(keep)
    out = []
    for P in Ps:
        packed = np.full((keep.shape[0], K, 3), _FAR, dtype=dtype)
        packed[rows, slot[rows, cols]] = P[rows, cols]
        out.append(packed)
    return out


def _norm3(x: np.ndarray) -> np.ndarray:
    """(..., 3) → (...,) Euclidean norms (numpy's reduction over a last axis of 3 is several times slower)."""
    return np.sqrt(x[..., 0] ** 2 + x[..., 1] ** 2 + x[..., 2] ** 2)


def shifted_clearance(aperture, P: np.ndarray, D: np.ndarray, params: ApertureTermParams,
                      P_body: np.ndarray | None = None) -> np.ndarray:
    """(M, K, 3) target points in the tool's body frame and (G, 3) shifts of the tool in the opening's plane
    (or (M, G, 3), each particle's own) → (M, G): how far (m) the target's points in the opening stay from
    its edge (the ring's inner edge, and the body's side of a half ring) with the tool moved by each shift,
    or −inf where the aperture term would not pass there (fewer than ``points_for_pass`` in the opening, or
    any on its rim or in the tool's body; the same tests as :meth:`~h2a_drake.tasks.base.Aperture.classify`
    and ``in_body``). ``P_body``: the points tested against the body (default ``P``).

    A shift in the plane leaves each point's height along the axis, so the slab test is made once; the rest
    runs in float32 on (M, G, K) arrays."""
    f32 = np.float32
    P = np.asarray(P, f32)
    D = np.asarray(D, f32)
    D = D[None] if D.ndim == 2 else D  # (1 or M, G, 3)
    c, n = np.asarray(aperture.center, f32), np.asarray(aperture.axis, f32)
    rel = P - c
    slab = np.abs(rel @ n) <= aperture.half_thickness  # (M,K), shift-invariant
    rel_in = rel - (rel @ n)[..., None] * n  # in the plane
    # Per coordinate, (M,1,K) points against (1 or M,G,1) shifts: the (M,G,K,3) differences cost twice as
    # much to form and reduce (the same float32 arithmetic either way).
    Dc = [D[:, :, None, i] for i in range(3)]
    off = [rel_in[:, None, :, i] - Dc[i] for i in range(3)]  # the point from the moved opening's centre
    r2 = off[0] * off[0] + off[1] * off[1] + off[2] * off[2]  # (M,G,K)
    tol, r = params.tolerance, aperture.radius
    open_side = slab[:, None]
    edge_side = None
    if aperture.side is not None:
        sd = np.asarray(aperture.side, f32)
        edge_side = off[0] * sd[0] + off[1] * sd[1] + off[2] * sd[2] - f32(aperture.side_offset)
        open_side = open_side & (edge_side >= 0.0)
    inside = open_side & (r2 <= r * r)
    blocked = (open_side & (r2 >= (r + tol) ** 2) & (r2 <= (r + aperture.rim) ** 2)).any(axis=-1)
    if aperture.body_radius > 0.0:
        Pb = P if P_body is None else np.asarray(P_body, f32)
        blocked |= aperture.in_body_xyz(*(Pb[:, None, :, i] - Dc[i] for i in range(3)), tol).any(axis=-1)
    edge = r - np.sqrt(r2)
    if edge_side is not None:
        edge = np.minimum(edge, edge_side)
    clearance = np.where(inside, edge, np.inf).min(axis=-1)
    ok = (inside.sum(axis=-1) >= params.points_for_pass) & ~blocked
    return np.where(ok, clearance, -np.inf).astype(float)


def _plane_basis(aperture) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors spanning the opening's plane."""
    n = np.asarray(aperture.axis, float)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def snap_shifts(aperture, radius: float, step: float) -> np.ndarray:
    """(G, 3) shifts of the tool in its body frame, in the opening's plane, within ``radius`` on a grid of
    ``step``, smallest first (the first is zero)."""
    u, v = _plane_basis(aperture)
    n_steps = int(np.floor(radius / step + 1e-9)) if step > 0.0 else 0
    g = step * np.arange(-n_steps, n_steps + 1)  # through zero
    a, b = (x.reshape(-1) for x in np.meshgrid(g, g, indexing="ij"))
    keep = np.hypot(a, b) <= radius + 1e-9
    D = a[keep, None] * u + b[keep, None] * v
    return D[np.argsort(np.linalg.norm(D, axis=1), kind="stable")]


@dc.dataclass
class Snap:
    """What :func:`aperture_snap` did to each of M particles."""

    length: np.ndarray  # (M,) m the segment was moved (0 where it passed best unmoved or where nothing passes)
    clearance: np.ndarray  # (M,) m of the target's points from the opening's edge, as moved (−inf: no pass)


def _at_end(X_BA: np.ndarray, Q: np.ndarray, X_WBc, X_AcA) -> tuple[np.ndarray, np.ndarray]:
    """The tool's body in W where each particle's segment ends, (M,4,4), and the target's (N,3) points in it,
    (M,N,3)."""
    X_WT = np.asarray(X_WBc, float) @ X_BA[:, -1] @ np.asarray(X_AcA, float)
    X_TW = np.linalg.inv(X_WT)
    return X_WT, Q[None] @ np.swapaxes(X_TW[:, :3, :3], -1, -2) + X_TW[:, None, :3, 3]


def aperture_snap(X_BA: np.ndarray, Q_W: np.ndarray, X_WBc: np.ndarray, X_AcA: np.ndarray, aperture,
                  params: ApertureTermParams) -> tuple[np.ndarray, Snap]:
    """Moves each particle's object–object segment rigidly to where its end threads the opening best.

    ``X_BA`` (M,H,4,4): the tool's cloud frame in the target's; ``Q_W`` (N,3) the target's observed points;
    ``X_WBc`` the target's cloud frame; ``X_AcA`` the tool's body in its cloud frame. Of the shifts of
    :func:`snap_shifts` (in the opening's plane, up to ``snap_radius``), each particle takes the one whose end
    passes the aperture term with the most clearance (:func:`shifted_clearance`) less ``snap_length_cost``
    per metre moved, and all its waypoints move by it (a rigid move keeps the approach's shape about the
    target); nothing moves where no shift passes.

    Why: the hang's object–object prior ends its samples within 2-3 cm of a branch more often than it
    threads the handle's 2.5 cm hole (HangMugTree S2 seeds 102 and 103, 64 unsteered samples: 0 and 3 %
    threaded, 6 and 14 % within a 2 cm shift), so steering's potential was flat for all but a few particles
    and, after the first resamplings on the grasp's and IK's terms, it had none left near a branch; and a
    hang that passes with its branch against the ring's inner edge (S2 seed 103: the branch axis 2.06 cm
    from the ring's centre of a 2.5 cm hole) meets the ring on the way and stops short of the branch."""
    X_BA = np.asarray(X_BA, float)
    M = X_BA.shape[0]
    Q = np.asarray(Q_W, float).reshape(-1, 3)
    if not len(Q):
        return X_BA, Snap(np.zeros(M), np.full(M, -np.inf))
    X_WT, P = _at_end(X_BA, Q, X_WBc, X_AcA)
    # what any shift's tests can look at: the slab's points near the opening, and the points near the body
    R = max(params.snap_radius, 0.0)
    c, n = np.asarray(aperture.center, float), np.asarray(aperture.axis, float)
    along = (P - c) @ n
    near_ring = (np.abs(along) <= aperture.half_thickness) & (
        _norm3(P - c - along[..., None] * n) <= aperture.radius + aperture.rim + R)
    (P_ring,) = _kept(near_ring, P)
    body_c, body_r = _body_sphere(aperture)
    (P_body,) = _kept(_norm3(P - body_c) <= body_r + R, P) if body_r > 0.0 else (P_ring,)
    # Coarse to fine: a grid of twice the step over the disc, then the step's 3 x 3 about each particle's best.
    u, v = _plane_basis(aperture)
    fine = params.snap_step * np.array([[a, b] for a in (-1, 0, 1) for b in (-1, 0, 1)], float) @ np.stack([u, v])
    best, shift_T = np.full(M, -np.inf), np.zeros((M, 3))
    for stage in ("coarse", "fine"):
        # (1,G,3) for all, or (M,9,3) about each particle's best (its moves beyond the radius not allowed)
        D = snap_shifts(aperture, R, 2.0 * params.snap_step)[None] if stage == "coarse" else shift_T[:, None] + fine
        length = np.linalg.norm(D, axis=-1)
        value = shifted_clearance(aperture, P_ring, D, params, P_body) - params.snap_length_cost * length  # (M,G)
        value = np.where(length <= R + 1e-9, value, -np.inf)
        j = np.argmax(value, axis=1)
        better = value[np.arange(M), j] > best
        best = np.where(better, value[np.arange(M), j], best)
        shift_T = np.where(better[:, None], np.broadcast_to(D, (M,) + D.shape[1:])[np.arange(M), j], shift_T)
    # shift_T: (M,3) in the body frame; zero where nothing passed
    shift_B = np.einsum("ji,mjk,mk->mi", np.asarray(X_WBc, float)[:3, :3], X_WT[:, :3, :3], shift_T)
    out = X_BA.copy()
    out[:, :, :3, 3] += shift_B[:, None]
    length = np.linalg.norm(shift_T, axis=1)
    return out, Snap(length, np.where(np.isfinite(best), best + params.snap_length_cost * length, -np.inf))


def aperture_insertion(X_BA: np.ndarray, Q_W: np.ndarray, X_WBc: np.ndarray, X_AcA: np.ndarray, aperture,
                       params: ApertureTermParams) -> tuple[np.ndarray, np.ndarray]:
    """Ends each particle's object–object segment with a straight slide along the target through its opening.

    Arguments as :func:`aperture_snap`. At the segment's end, the target's points that pass through the
    opening (within its radius of its axis and ``insert_fit_length`` along it) give the line the slide
    follows (their principal axis: a branch's, which need not be the opening's axis: a mug hangs with the
    branch oblique through its hole); they run out along it on either side, and where they end (the first
    gap of ``insert_gap``: a branch's tip) plus the slab's half thickness and ``insert_margin`` is how far the
    slide must start; the side where that is shorter is the way in. The last ``insert_waypoints`` waypoints
    then move the tool, turned as at the end, from there onto the end in equal steps, and the waypoints before
    them lead to where the slide starts without coming nearer the end along the way in (:func:`_way_to_slide`).
    Particles whose slide would be longer than ``insert_max`` either way keep their waypoints. Returns the
    moved (M,H,4,4) and each slide's length (m; NaN: none).

    Why: the prior's hangs bring the handle onto the branch from the side as often as along it (HangMugTree
    S2 seed 103: the branch's axis 6.7 → 2.0 cm from the ring's centre over two waypoints, half way along the
    branch), and a closed ring can only take a branch by its tip: the mug met the branch 2 cm short of the
    planned pose and fell when the hand opened."""
    X_BA = np.asarray(X_BA, float)
    M, H = X_BA.shape[:2]
    L = min(int(params.insert_waypoints), H)
    Q = np.asarray(Q_W, float).reshape(-1, 3)
    if L < 2 or not len(Q):
        return X_BA, np.full(M, np.nan)
    X_WBc, X_AcA = np.asarray(X_WBc, float), np.asarray(X_AcA, float)
    X_WT, P = _at_end(X_BA, Q, X_WBc, X_AcA)
    c, n = np.asarray(aperture.center, float), np.asarray(aperture.axis, float)
    # Only the points within reach of either test below: each fit takes points within the hole's radius of a
    # line through the last fit's mean and insert_fit_length along it (three fits from the opening's centre),
    # and the depth is decided by the points in the hole's cylinder short of insert_max + insert_gap (with a
    # gap farther out, the slide would be longer than insert_max anyway).
    reach = max(3.0 * np.hypot(params.insert_fit_length, aperture.radius),
                params.insert_max + params.insert_gap + aperture.radius)
    (P,) = _kept(_norm3(P - c) <= reach, P, dtype=float)
    # The line (sliding along the opening's axis instead, a branch 15 deg off it leaves a 2.5 cm hole within
    # 6 cm): the points through the hole, then twice those within half its radius of the line fitted to the
    # last (a post or another branch among the first tilts the first fit).
    e, origin = np.repeat(n[None], M, axis=0), np.repeat(c[None], M, axis=0)
    for radius in (aperture.radius, 0.5 * aperture.radius, 0.5 * aperture.radius):
        along = np.einsum("mni,mi->mn", P - origin[:, None], e)
        off = _norm3(P - origin[:, None] - along[..., None] * e[:, None])
        w = ((off <= radius) & (np.abs(along) <= params.insert_fit_length)).astype(float)
        count = w.sum(axis=1)
        mean = (w[..., None] * P).sum(axis=1) / np.maximum(count, 1.0)[:, None]
        centred = P - mean[:, None]
        _, vectors = np.linalg.eigh(np.swapaxes(centred * w[..., None], 1, 2) @ centred)
        fit = vectors[..., -1] * np.sign(vectors[..., -1] @ n + 1e-12)[:, None]
        good = count >= 3
        e = np.where(good[:, None], fit, e)
        origin = np.where(good[:, None], mean, origin)
    along = np.einsum("mni,mi->mn", P - c, e)
    in_cylinder = _norm3(P - c - along[..., None] * e[:, None]) <= aperture.radius
    depth = np.full((2, M), np.inf)
    for k, sign in enumerate((1.0, -1.0)):  # the tool comes from the sign·e side
        a = np.where(in_cylinder & (sign * along > 0.0), sign * along, _FAR)
        a = np.sort(np.concatenate([np.zeros((M, 1)), a], axis=1), axis=1)  # from the end's own slab outwards
        gap = np.diff(a, axis=1) > params.insert_gap  # (M,N); the step to the padding is one too
        first = np.argmax(gap, axis=1)  # where the points run out (the last point before the first gap)
        ends = a[np.arange(M), first]
        depth[k] = np.where(gap.any(axis=1), ends, np.inf) + aperture.half_thickness + params.insert_margin
    side = np.argmin(depth, axis=0)
    d = depth[side, np.arange(M)]
    ok = d <= params.insert_max
    sign = np.where(side == 0, 1.0, -1.0)
    n_W = np.einsum("mij,mj->mi", X_WT[:, :3, :3], e)  # the way in, in W
    f = np.linspace(1.0, 0.0, L)  # the share of the slide still to go at each of the last L waypoints
    X_WTs = np.repeat(X_WT[:, None], L, axis=1)
    X_WTs[..., :3, 3] += (sign * d)[:, None, None] * f[None, :, None] * n_W[:, None]
    X_WTs = np.concatenate([_way_to_slide(X_WBc @ X_BA[:, :H - L] @ X_AcA, X_WTs[:, 0], sign[:, None] * n_W, d),
                            X_WTs], axis=1)
    X_BAs = np.linalg.inv(X_WBc) @ X_WTs @ np.linalg.inv(X_AcA)
    out = X_BA.copy()
    out[ok] = X_BAs[ok]
    return out, np.where(ok, d, np.nan)


def _way_to_slide(X_WT: np.ndarray, X_WT_start: np.ndarray, out_W: np.ndarray, depth: np.ndarray,
                  tolerance: float = 1e-3) -> np.ndarray:
    """(M,K,4,4) the tool's body at the waypoints before a slide → the same waypoints leading to the slide's
    start: the prior's, up to the first that comes nearer the end than the slide starts (measured along the
    way in, ``out_W`` (M,3) pointing out of the opening, the slide's start ``depth`` (M,) out), then the pose
    interpolated (position linearly, rotation along the geodesic) from the last before it, or from the first
    waypoint where none is beyond, to the slide's start ``X_WT_start`` (M,4,4).

    Why: the prior's hangs come onto the branch from the side, and only their last waypoints were replaced by
    the slide (HangMugTree S1 seed 106 and S2 seed 111, session 16: waypoints 7-9 brought the mug to within
    5-8 mm of the end from the side, into and over the branch, and waypoint 10 took it 8.6 cm back out along
    the branch to where the slide starts). Every waypoint kept lies at least as far out as the slide's start,
    and so does each interpolated one when it starts from one of them (a half-space is convex): the tool
    meets the branch only on the slide."""
    M, K = X_WT.shape[:2]
    if K == 0:
        return X_WT
    end = X_WT_start[:, None, :3, 3] - depth[:, None, None] * out_W[:, None]  # where the slide ends
    out_along = np.einsum("mki,mi->mk", X_WT[..., :3, 3] - end, out_W)
    inside = out_along < depth[:, None] - tolerance
    first = np.where(inside.any(axis=1), np.argmax(inside, axis=1), K)  # (M,) K: all beyond, kept
    anchor = np.maximum(first - 1, 0)
    k = np.arange(K)[None]
    f = np.clip((k - anchor[:, None]) / np.maximum(K - anchor, 1)[:, None], 0.0, 1.0)  # 1 at the slide's start
    moved = (k >= first[:, None]) & (k > anchor[:, None])  # (M,K)
    X_a = X_WT[np.arange(M), anchor]  # (M,4,4)
    w = Rotation.from_matrix(np.swapaxes(X_a[:, :3, :3], 1, 2) @ X_WT_start[:, :3, :3]).as_rotvec()  # (M,3)
    R = X_a[:, None, :3, :3] @ Rotation.from_rotvec((f[..., None] * w[:, None]).reshape(-1, 3)).as_matrix(
        ).reshape(M, K, 3, 3)
    p = X_a[:, None, :3, 3] + f[..., None] * (X_WT_start[:, None, :3, 3] - X_a[:, None, :3, 3])
    out = X_WT.copy()
    out[..., :3, :3] = np.where(moved[..., None, None], R, X_WT[..., :3, :3])
    out[..., :3, 3] = np.where(moved[..., None], p, X_WT[..., :3, 3])
    return out


@dc.dataclass
class CompositionResult:
    method: str
    success: bool  # the chosen particle passes the feasibility threshold
    segments: list  # chosen particle's Segment per phase (M = 1)
    widths: list  # per phase (16,) widths or None
    assembly: Assembly  # of the chosen particle
    report: dict  # its score terms
    num_evaluations: int
    wall_time_s: float
    history: list  # steering: per-step score summaries (for views)
    final_scores: np.ndarray  # (M,) of all final particles
    #: The next compositions to plan when the chosen one fails in the trajectory optimiser, best first
    #: (see :attr:`ComposeParams.plan_candidates`); each with no alternatives of its own.
    alternatives: list = dc.field(default_factory=list)
    #: Composition attempts made (see :attr:`ComposeParams.restarts`), and whether a further one was due but
    #: not started for :attr:`ComposeParams.restart_time_budget_s`.
    attempts: int = 1
    stopped_for_time: bool = False
    #: ... of which steering gave up this many after a few steps (:attr:`ComposeParams.abandon_after`).
    abandoned: int = 0


#: Seed offset between composition attempts (see :attr:`ComposeParams.restarts`).
RESTART_SEED_STRIDE = 7919


@dc.dataclass
class ComposeParams:
    method: str = "steering"  # or "rejection"
    steering: SteeringParams = dc.field(default_factory=SteeringParams)
    feasible_cost: float = 0.5  # a composition is feasible when its weighted cost is below this
    rejection_batch: int = 64
    #: Compositions handed to the trajectory optimiser, tried in order until one plans: the chosen one, then
    #: the next distinct particles (steering: by final score; rejection: the next accepted samples, then by
    #: score). S is a cheap proxy of the planner's checks (2 cm distance-field cells against its 5 mm
    #: voxels), so its best particle is sometimes refused where the runner-up plans.
    plan_candidates: int = 3
    #: When the chosen composition is infeasible, compose again from fresh noise, up to this many times, and
    #: keep the best. Steering's particles collapse onto one mode within a few steps (HangMugTree seeds
    #: 100-105, session 9: 63 or 64 of the 64 final particles threaded a branch in 10 of 18 trials, none in 7,
    #: 27 in one), so an infeasible run is better restarted than trusted. Rejection gets the same rule:
    #: another full budget while it has accepted nothing, so the two spend the same Γ evaluations per attempt.
    restarts: int = 2
    #: ... and while all attempts together score at most this many segment samples (Γ evaluations × interaction
    #: phases; an attempt is M·(T+1)·K): three attempts of a two-phase task (the hang, the pour: ~7 s each on a
    #: core), one of PrepareTable's four phases (~20 s). Counted, not timed, so a plan stays reproducible under
    #: its seed on any machine.
    max_segment_evaluations: int = 3 * 64 * 21 * 2
    #: ... and while the time so far plus one more whole attempt, at the mean time per Γ + S call of the attempts
    #: so far, stays within this many seconds (None: no time rule). One ``h2a run`` must plan in 30 s on 2
    #: cores (issue 7), and the trajectory optimiser takes 3-5 s after the composition: on one core an attempt
    #: takes ~10 s for the Panda's hang (two fit), ~15 s for TIAGo's (one does; three took its plans to 50 s).
    #: The one rule here that depends on the machine, like the trajectory optimiser's own time budgets; the
    #: result records the attempts made.
    restart_time_budget_s: float | None = 22.0
    #: Steering gives up an attempt when, after this many reverse steps (0: never), no particle passes the
    #: task's aperture term (no branch threads any handle: every particle misses it wholly), and composes
    #: again from fresh noise, where the restart rules above leave room for another whole attempt after it
    #: (the last one allowed always runs to the end). Why: the particles collapse onto one mode within a few
    #: steps, and one that no particle threads stays so (TIAGo's HangMugTree S2 seed 106, session 16: 3, 1, 0
    #: of 64 particles threaded at the first three steps, none at any later one); TIAGo's whole attempt
    #: (~15 s) left no room for a second in the time budget, so such a trial spent its one attempt on a
    #: composition S already called infeasible. Tasks without an aperture term never give up.
    abandon_after: int = 5


def compose(problem: CompositionProblem, params: ComposeParams) -> CompositionResult:
    """Steering (Alg. 3) or rejection at the same Γ budget; returns the chosen composition."""
    t0 = time.perf_counter()
    feasible = lambda s: -np.asarray(s) <= params.feasible_cost  # noqa: E731
    if params.method not in ("steering", "rejection"):
        raise H2AError(f"unknown composition method {params.method!r} (steering or rejection)")
    if params.restarts < 0:
        raise H2AError(f"compose: restarts must be >= 0, got {params.restarts}")
    runs, evaluations = [], 0
    M, K = params.steering.num_particles, len(problem.priors)
    calls = problem.priors[0].num_steps + 1  # Γ + S calls of a whole steering attempt
    budget = M * calls  # Γ evaluations per attempt
    per_attempt = budget * K
    budget_s = params.restart_time_budget_s
    stopped_for_time, abandoned, spent = False, 0, [0.0, 0]  # time and Γ + S calls of the attempts so far

    def whole_attempt_s() -> float:  # the mean duration of an attempt, from those so far
        return spent[0] / max(spent[1], 1) * calls

    for attempt in range(params.restarts + 1):
        # (an attempt given up was one with room for a whole one after it: that one is always made)
        if runs and evaluations * K + per_attempt > params.max_segment_evaluations:
            break
        elapsed = time.perf_counter() - t0
        if runs and budget_s is not None and elapsed + whole_attempt_s() > budget_s:
            stopped_for_time = True
            break
        seed = params.steering.seed + RESTART_SEED_STRIDE * attempt
        t_attempt = time.perf_counter()
        if params.method == "steering":

            def give_up(record, attempt=attempt, t_attempt=t_attempt) -> bool:
                done = problem.priors[0].num_steps - record.step  # reverse steps taken in this attempt
                if params.abandon_after <= 0 or done != params.abandon_after or attempt >= params.restarts:
                    return False
                terms = getattr(getattr(problem, "last_scores", None), "terms", {})
                if "aperture" not in terms or not np.all(np.asarray(terms["aperture"]) >= 1.0):
                    return False  # some particle threads (or the task has no opening to thread)
                if (evaluations + M * done) * K + per_attempt > params.max_segment_evaluations:
                    return False  # no whole attempt would follow
                now = time.perf_counter()
                if budget_s is not None:
                    mean = (spent[0] + now - t_attempt) / (spent[1] + done) * calls
                    if now - t0 + mean > budget_s:
                        return False
                return True

            result = steer(problem.priors, problem.scorer, dc.replace(params.steering, seed=seed), abandon=give_up)
            accepted = None
            history = [{"step": h.step, "ess": h.ess, "resampled": h.resampled, "attempt": attempt,
                        "score_max": float(np.max(h.scores)),
                        "score_mean": float(np.mean(h.scores[np.isfinite(h.scores)]))
                        if np.isfinite(h.scores).any() else float("-inf")} for h in result.history]
            made = len(result.history) + (0 if result.abandoned else 1)
        else:
            result = rejection_sample(problem.priors, problem.scorer, feasible, budget,
                                      batch=params.rejection_batch, seed=seed)
            accepted, history, made = result.accepted, [], calls
        spent[0] += time.perf_counter() - t_attempt
        spent[1] += made
        evaluations += result.num_evaluations
        if getattr(result, "abandoned", False):
            abandoned += 1
            continue
        runs.append((result.segments, np.asarray(result.scores, float), result.best, accepted, history))
        if bool(feasible(result.scores[result.best])):
            break
    # The attempt whose chosen composition scores best (the first feasible one, as the loop stops there).
    xs, final_scores, best, accepted, _ = max(runs, key=lambda r: r[1][r[2]])
    history = [h for r in runs for h in r[4]]  # every attempt's steps
    order = _candidate_order(final_scores, best, accepted, params.plan_candidates)

    def one(index: int) -> CompositionResult:
        chosen = [x[index:index + 1] for x in xs]
        segments, widths = problem.segments(chosen)
        assembly, scores = problem.evaluate(chosen)
        return CompositionResult(
            method=params.method,
            success=bool(scores.total[0] <= params.feasible_cost),
            segments=segments,
            widths=[None if w is None else w[0] for w in widths],
            assembly=assembly,
            report=scores.particle_report(0),
            num_evaluations=int(evaluations),
            wall_time_s=time.perf_counter() - t0,
            history=history,
            final_scores=final_scores,
            attempts=len(runs) + abandoned,
            stopped_for_time=stopped_for_time,
            abandoned=abandoned,
        )

    out = one(order[0])
    out.alternatives = [one(i) for i in order[1:]]
    out.wall_time_s = time.perf_counter() - t0
    return out


def _candidate_order(scores: np.ndarray, best: int, accepted: np.ndarray | None, k: int) -> list[int]:
    """Up to ``k`` particle indices, ``best`` first, then distinct ones (by score) in order of preference:
    the accepted ones in sampling order (rejection), then by score; non-finite scores never."""
    order = [int(best)]
    seen = {round(float(scores[best]), 9)}
    first = [] if accepted is None else list(np.flatnonzero(accepted))
    rest = [int(i) for i in np.argsort(-scores, kind="stable")]
    for i in first + rest:
        if len(order) >= max(int(k), 1):
            break
        key = round(float(scores[i]), 9)
        if np.isfinite(scores[i]) and key not in seen:
            order.append(int(i))
            seen.add(key)
    return order
