"""Particle-filter steering over the joint reverse diffusion of K segment priors (paper §4, appendix Alg. 3).

A *segment prior* is anything with this per-step interface, batched over M particles (see
:class:`SegmentPrior`); its conditioning (point-cloud encodings) is bound once per plan. A *scorer* maps the K
denoised segment estimates of every particle to a soft score S (higher is better) — in the application it is
Γ (assembly into a robot trajectory) followed by S (IK residual, collision margin, ...), vectorised over M.

Alg. 3, per reverse step t = T … 1:
    x̂⁰ᵏ ← Tweedie(xᵏ_t)  for every prior k;   τ_i ← Γ(x̂⁰¹ᐟᴷ_i);   w_i ∝ exp(β S(τ_i));
    normalise, resample;   xᵏ_{t−1} ~ p_θk(· | x̃ᵏ_t).
Then i* = argmax_i S(Γ(x_0,i)) and τ* = Γ(x_0,i*).

Weights are kept as log-weights. ``SteeringParams`` chooses the resampling scheme (systematic or multinomial),
whether to resample every step (Alg. 3 verbatim) or only when the effective sample size drops below
``ess_threshold · M`` (the twisted-diffusion-sampler practice), and the potential: ``absolute`` adds β·S_t at
each step (Alg. 3), ``incremental`` adds β·(S_t − S_{t+1}) so that the product of potentials telescopes to
exp(β S_final) (exact SMC targeting p(x) exp(β S)).
"""

from __future__ import annotations

import dataclasses as dc
from typing import Callable, Protocol, Sequence

import numpy as np
import torch


class SegmentPrior(Protocol):
    """The per-step API a diffusion prior offers steering (batched over particles, conditioning bound)."""

    num_steps: int  # reverse steps T

    def sample_noise(self, num: int, generator: torch.Generator) -> torch.Tensor:
        """x_T ~ N(0, I), shape (M, ...)."""

    def denoise(self, x_t: torch.Tensor, step: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(ε̂, x̂_0) at reverse step index ``step`` (T-1 … 0)."""

    def reverse_step(self, x_t: torch.Tensor, step: int, eps: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """x_{t-1} given x_t and ε̂."""


Scorer = Callable[[Sequence[torch.Tensor]], np.ndarray]
"""Maps K tensors (M, ...) of clean-segment estimates to (M,) scores, higher is better (−inf allowed)."""


@dc.dataclass
class SteeringParams:
    num_particles: int = 64
    beta: float = 5.0
    resampling: str = "systematic"  # or "multinomial"
    resample_every_step: bool = False
    ess_threshold: float = 0.5
    potential: str = "absolute"  # or "incremental"
    seed: int = 0

    def validate(self) -> None:
        if self.num_particles < 1:
            raise ValueError("num_particles must be >= 1")
        if self.resampling not in ("systematic", "multinomial"):
            raise ValueError(f"unknown resampling {self.resampling!r}")
        if self.potential not in ("absolute", "incremental"):
            raise ValueError(f"unknown potential {self.potential!r}")
        if not 0.0 <= self.ess_threshold <= 1.0:
            raise ValueError("ess_threshold must be in [0, 1]")


@dc.dataclass
class SteeringStep:
    """What happened at one reverse step (for views and logs)."""

    step: int
    scores: np.ndarray  # (M,) S of the Tweedie estimates
    ess: float
    resampled: bool
    x0_hat: list  # K arrays (M, ...) of the Tweedie estimates (before resampling)


@dc.dataclass
class SteeringResult:
    segments: list  # K tensors (M, ...): the final clean particles x_0
    scores: np.ndarray  # (M,) S(Γ(x_0))
    best: int  # i*
    num_evaluations: int  # Γ evaluations (particles scored, summed over calls)
    history: list  # SteeringStep per reverse step
    abandoned: bool = False  # stopped by ``steer``'s ``abandon`` (segments: that step's Tweedie estimates)


def effective_sample_size(log_w: np.ndarray) -> float:
    w = _normalised(log_w)
    return float(1.0 / np.sum(w**2))


def _normalised(log_w: np.ndarray) -> np.ndarray:
    log_w = np.asarray(log_w, float)
    finite = np.isfinite(log_w)
    if not finite.any():
        return np.full(len(log_w), 1.0 / len(log_w))
    m = np.max(log_w[finite])
    w = np.where(finite, np.exp(log_w - m), 0.0)
    return w / w.sum()


def systematic_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Ancestor indices (M,) by systematic resampling of normalised ``weights``."""
    m = len(weights)
    positions = (rng.random() + np.arange(m)) / m
    cumulative = np.cumsum(weights)
    cumulative[-1] = 1.0
    return np.searchsorted(cumulative, positions, side="right").clip(0, m - 1)


def multinomial_resample(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return rng.choice(len(weights), size=len(weights), replace=True, p=weights)


def steer(priors: Sequence[SegmentPrior], scorer: Scorer, params: SteeringParams,
          on_step: Callable[[SteeringStep], None] | None = None,
          abandon: Callable[[SteeringStep], bool] | None = None) -> SteeringResult:
    """Runs Alg. 3 and returns the final particles, their scores and i*.

    ``abandon``, called after each step's weighting and resampling: True stops the run there, and the result
    holds that step's Tweedie estimates and their scores, ``abandoned`` set (a caller that restarts from fresh
    noise when a run is going nowhere; see :attr:`~h2a_drake.steering.compose.ComposeParams.abandon_after`)."""
    params.validate()
    if not priors:
        raise ValueError("steering needs at least one segment prior")
    num_steps = priors[0].num_steps
    if any(p.num_steps != num_steps for p in priors):
        raise ValueError("all segment priors must use the same number of reverse steps")
    m = params.num_particles
    gen = torch.Generator().manual_seed(params.seed)
    rng = np.random.default_rng(params.seed)
    xs = [p.sample_noise(m, gen) for p in priors]
    log_w = np.zeros(m)
    prev_scores = np.zeros(m)
    history = []
    evaluations = 0
    for step in reversed(range(num_steps)):
        eps_hat, x0_hat = zip(*(p.denoise(x, step) for p, x in zip(priors, xs)))
        scores = np.asarray(scorer(list(x0_hat)), float)
        evaluations += m
        if scores.shape != (m,):
            raise ValueError(f"scorer returned shape {scores.shape}, expected ({m},)")
        scores = np.where(np.isnan(scores), -np.inf, scores)
        if params.potential == "absolute":
            increment = params.beta * scores
        else:
            increment = params.beta * (np.where(np.isfinite(scores), scores, -1e9) - prev_scores)
        log_w = log_w + increment
        w = _normalised(log_w)
        ess = float(1.0 / np.sum(w**2))
        resample = params.resample_every_step or ess < params.ess_threshold * m
        if resample:
            sample = systematic_resample if params.resampling == "systematic" else multinomial_resample
            ancestors = torch.as_tensor(sample(w, rng))
            xs = [x[ancestors] for x in xs]
            eps_hat = [e[ancestors] for e in eps_hat]
            prev_scores = np.where(np.isfinite(scores), scores, -1e9)[ancestors.numpy()]
            log_w = np.zeros(m)
        else:
            prev_scores = np.where(np.isfinite(scores), scores, -1e9)
        record = SteeringStep(step, scores, ess, bool(resample), [x.detach().cpu().numpy() for x in x0_hat])
        history.append(record)
        if on_step is not None:
            on_step(record)
        if abandon is not None and abandon(record):
            return SteeringResult(list(x0_hat), scores, int(np.argmax(scores)), evaluations, history, abandoned=True)
        xs = [p.reverse_step(x, step, e, gen) for p, x, e in zip(priors, xs, eps_hat)]
    final_scores = np.asarray(scorer(xs), float)
    evaluations += m
    final_scores = np.where(np.isnan(final_scores), -np.inf, final_scores)
    return SteeringResult(xs, final_scores, int(np.argmax(final_scores)), evaluations, history)


@dc.dataclass
class RejectionResult:
    segments: list  # K tensors (N, ...) of every complete sample drawn
    scores: np.ndarray  # (N,)
    best: int
    accepted: np.ndarray  # (N,) bool: feasible
    num_evaluations: int


def rejection_sample(priors: Sequence[SegmentPrior], scorer: Scorer, feasible: Callable[[np.ndarray], np.ndarray],
                     budget_evaluations: int, batch: int = 64, seed: int = 0,
                     stop_at_first: bool = False) -> RejectionResult:
    """The paper's "Reject Sampling (No Steering)": independent full reverse chains, Γ only on complete samples.

    Draws batches until ``budget_evaluations`` Γ evaluations are spent (or, with ``stop_at_first``, a feasible
    sample is found). ``feasible`` maps scores to the hard verdict.
    """
    gen = torch.Generator().manual_seed(seed)
    num_steps = priors[0].num_steps
    all_x: list[list[torch.Tensor]] = [[] for _ in priors]
    all_s = []
    used = 0
    while used < budget_evaluations:
        n = min(batch, budget_evaluations - used)
        xs = [p.sample_noise(n, gen) for p in priors]
        for step in reversed(range(num_steps)):
            eps_hat = [p.denoise(x, step)[0] for p, x in zip(priors, xs)]
            xs = [p.reverse_step(x, step, e, gen) for p, x, e in zip(priors, xs, eps_hat)]
        s = np.asarray(scorer(xs), float)
        s = np.where(np.isnan(s), -np.inf, s)
        used += n
        for k, x in enumerate(xs):
            all_x[k].append(x)
        all_s.append(s)
        if stop_at_first and np.any(feasible(s)):
            break
    scores = np.concatenate(all_s)
    segments = [torch.cat(parts) for parts in all_x]
    accepted = np.asarray(feasible(scores), bool)
    best = int(np.flatnonzero(accepted)[0]) if accepted.any() else int(np.argmax(scores))
    return RejectionResult(segments, scores, best, accepted, used)
