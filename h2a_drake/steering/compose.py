"""Composition of a task skeleton's interaction phases from diffusion priors, scored by Γ and S.

This binds the pieces together for one plan: the priors (one per interaction phase, conditioned on the
observed object clouds and encoded once), Γ (:func:`h2a_drake.planning.assembly.assemble`) and S
(:func:`h2a_drake.planning.score.score`), and runs either steering (Alg. 3) or the rejection baseline.

Frames. The agent–object prior's τ^e is X_AE in the object's *body* frame (its catalogue frame: bottom
centre, +z up), as the simulated grasps were recorded. The object–object prior's X_BA(h) relates *cloud
frames*: origin at the observed cloud's centroid, axes parallel to the world's (the convention of the
video stage, :func:`h2a_drake.video.fitting.object_frame_from_points`). At test time both are known for each
object (the body pose from perception's model fit, the cloud frame from its points), so the grasp is
re-expressed in the tool's cloud frame before Γ: X_AcE = X_AcA · X_AE.
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
import torch

from h2a_drake.errors import H2AError
from h2a_drake.planning.assembly import AGENT_OBJECT, OBJECT_OBJECT, Assembly, AssemblyParams, Segment, assemble
from h2a_drake.planning.score import ScoreParams, Scores, score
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


@dc.dataclass
class CompositionProblem:
    """Everything Γ and S need for one plan, fixed while the particles denoise."""

    phases: list[InteractionPhase]
    priors: list[BoundPrior]
    X_W_body: dict  # object -> (4,4) body-frame pose (perception's model fit)
    X_W_cloud: dict  # object -> (4,4) cloud frame (centroid, world axes)
    q_start: np.ndarray  # (7,)
    kin: object  # BatchedKinematics
    spheres: object  # RobotSpheres
    scene: object  # SceneClearance
    score_params: ScoreParams = dc.field(default_factory=ScoreParams)
    assembly_params: AssemblyParams = dc.field(default_factory=AssemblyParams)
    #: Object clouds in W (for the grasp term); None: no grasp term.
    object_clouds: dict | None = None
    grasp: "GraspTermParams" = dc.field(default_factory=lambda: GraspTermParams())
    #: Called with (assembly, S) after every scoring of the particles (e.g. to draw them as they denoise).
    observer: object = None

    def __post_init__(self):
        if len(self.phases) != len(self.priors):
            raise H2AError(f"{len(self.phases)} interaction phases but {len(self.priors)} priors")
        for ph in self.phases:
            for name in (ph.tool, ph.target):
                if name is not None and name not in self.X_W_cloud:
                    raise H2AError(f"phase {ph.name!r} needs object {name!r}, which perception did not find")

    def segments(self, x0s) -> tuple[list[Segment], list]:
        """Decoded priors' samples -> Γ segments (in cloud frames) and the per-phase hand widths."""
        segments, widths = [], []
        for ph, prior, x0 in zip(self.phases, self.priors, x0s):
            out = prior.decode(x0)
            poses = np.asarray(out.poses, float)
            if ph.kind == AGENT_OBJECT:
                X_AcA = np.linalg.inv(self.X_W_cloud[ph.tool]) @ self.X_W_body[ph.tool]
                poses = X_AcA[None, None] @ poses
            segments.append(Segment(ph.name, ph.kind, ph.tool, poses, ph.target))
            widths.append(None if out.width is None else np.asarray(out.width, float))
        return segments, widths

    def evaluate(self, x0s) -> tuple[Assembly, Scores]:
        segments, _ = self.segments(x0s)
        assembly = assemble(segments, self.X_W_cloud, self.kin, self.q_start, self.assembly_params)
        scores = score(assembly, self.kin, self.spheres, self.scene, self.score_params)
        if self.object_clouds:
            miss = grasp_miss(assembly, self.object_clouds, self.grasp)
            scores.terms["grasp"] = miss
            scores.weights["grasp"] = self.grasp.weight
            scores.total = scores.total + self.grasp.weight * miss
        return assembly, scores

    def scorer(self, x0s) -> np.ndarray:
        """Steering's S (higher is better): minus the weighted cost of the assembled trajectory."""
        assembly, scores = self.evaluate(x0s)
        if self.observer is not None:
            self.observer(assembly, -scores.total)
        return -scores.total


@dc.dataclass
class GraspTermParams:
    """The grasp term of S: is there object between the fingers where they close?

    The Panda's pads are about 1.8 × 1.9 cm at the TCP; the fingers close along E's y. A grasp (the last
    pose of an agent–object segment, as assembled) "misses" when no point of the tool's cloud lies in the
    slab the pads sweep: |x_E| < ``half_x``, |z_E| < ``half_z``, |y_E| < ``half_open``.
    """

    weight: float = 1.0
    half_x: float = 0.009
    half_z: float = 0.009
    half_open: float = 0.038
    points_for_hold: float = 4.0  # the term halves with every this many points in the slab
    approach: float = 0.09  # m the fingers travel along +z_E to the grasp (τ^e starts 8 cm back)
    finger_thickness: float = 0.016
    palm_offset: float = 0.046  # the palm's face behind the TCP, m


def grasp_miss(assembly: Assembly, object_clouds: dict, params: GraspTermParams) -> np.ndarray:
    """(M,) in [0, 1]: 1 when the fingers would close on nothing, → 0 with object points between them."""
    M = assembly.num_particles
    miss = np.zeros(M)
    n = 0
    for seg, X in zip(assembly.segments, assembly.X_WE):
        if seg.kind != AGENT_OBJECT or seg.tool not in object_clouds:
            continue
        P = np.asarray(object_clouds[seg.tool], float)
        if not len(P):
            continue
        # The achieved TCP pose at the grasp would be better; the target differs from it by the IK residual,
        # which S already penalises.
        X_WE = X[:, -1]  # (M,4,4)
        R, p = X_WE[:, :3, :3], X_WE[:, :3, 3]
        P_E = np.einsum("mji,mnj->mni", R, P[None] - p[:, None])  # (M,N,3)
        slab = (np.abs(P_E[..., 0]) < params.half_x) & (np.abs(P_E[..., 2]) < params.half_z)
        # Object on both sides of the closing centre: both pads squeeze it (not one pushing it away).
        left = (slab & (P_E[..., 1] > 0) & (P_E[..., 1] < params.half_open)).sum(axis=1)
        right = (slab & (P_E[..., 1] < 0) & (P_E[..., 1] > -params.half_open)).sum(axis=1)
        hold = 0.5 ** (np.minimum(left, right) / params.points_for_hold)
        # Object points in the volume the open fingers sweep on the approach along +z_E, or in the palm at
        # the grasp: the hand would push the object before closing.
        ay = np.abs(P_E[..., 1])
        swept = ((np.abs(P_E[..., 0]) < params.half_x + 0.002) & (P_E[..., 2] > -params.approach) & (P_E[..., 2] < 0.012)
                 & (ay > params.half_open - 0.002) & (ay < params.half_open + params.finger_thickness))
        palm = ((np.abs(P_E[..., 0]) < 0.03) & (ay < 0.1) & (P_E[..., 2] < -params.palm_offset)
                & (P_E[..., 2] > -params.palm_offset - 0.03))
        blocked = 1.0 - 0.5 ** ((swept | palm).sum(axis=1) / params.points_for_hold)
        miss += np.maximum(hold, blocked)
        n += 1
    return miss / max(n, 1)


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


@dc.dataclass
class ComposeParams:
    method: str = "steering"  # or "rejection"
    steering: SteeringParams = dc.field(default_factory=SteeringParams)
    feasible_cost: float = 0.5  # a composition is feasible when its weighted cost is below this
    rejection_batch: int = 64


def compose(problem: CompositionProblem, params: ComposeParams) -> CompositionResult:
    """Steering (Alg. 3) or rejection at the same Γ budget; returns the chosen composition."""
    t0 = time.perf_counter()
    feasible = lambda s: -np.asarray(s) <= params.feasible_cost  # noqa: E731
    if params.method == "steering":
        result = steer(problem.priors, problem.scorer, params.steering)
        xs, best, evaluations = result.segments, result.best, result.num_evaluations
        final_scores = result.scores
        history = [{"step": h.step, "ess": h.ess, "resampled": h.resampled,
                    "score_max": float(np.max(h.scores)), "score_mean": float(np.mean(h.scores[np.isfinite(h.scores)]))
                    if np.isfinite(h.scores).any() else float("-inf")} for h in result.history]
    elif params.method == "rejection":
        m = params.steering.num_particles
        budget = m * (problem.priors[0].num_steps + 1)
        result = rejection_sample(problem.priors, problem.scorer, feasible, budget, batch=params.rejection_batch,
                                  seed=params.steering.seed)
        xs, best, evaluations, final_scores, history = (result.segments, result.best, result.num_evaluations,
                                                        result.scores, [])
    else:
        raise H2AError(f"unknown composition method {params.method!r} (steering or rejection)")
    chosen = [x[best:best + 1] for x in xs]
    segments, widths = problem.segments(chosen)
    assembly, scores = problem.evaluate(chosen)
    report = scores.particle_report(0)
    return CompositionResult(
        method=params.method,
        success=bool(scores.total[0] <= params.feasible_cost),
        segments=segments,
        widths=[None if w is None else w[0] for w in widths],
        assembly=assembly,
        report=report,
        num_evaluations=int(evaluations),
        wall_time_s=time.perf_counter() - t0,
        history=history,
        final_scores=np.asarray(final_scores),
    )
