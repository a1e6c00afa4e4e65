"""Steering (Alg. 3) on the paper's Fig. 3 toy, resampling schemes, and the rejection baseline at equal budget."""

import dataclasses as dc
import types

import numpy as np
import pytest
import torch

from h2a_drake.steering.smc import (
    SteeringParams,
    effective_sample_size,
    multinomial_resample,
    rejection_sample,
    steer,
    systematic_resample,
)
from h2a_drake.steering.toy import ParallelConstraint, RingMixturePrior, toy_priors


def test_toy_prior_samples_its_mixture():
    prior = RingMixturePrior(centre=(0.0, 0.0), radius=1.0, sigma=0.05)
    gen = torch.Generator().manual_seed(0)
    x = prior.sample_noise(2000, gen)
    for step in reversed(range(prior.num_steps)):
        eps, _ = prior.denoise(x, step)
        x = prior.reverse_step(x, step, eps, gen)
    r = torch.linalg.norm(x, dim=1).numpy()
    assert abs(np.median(r) - 1.0) < 0.05 and np.mean(np.abs(r - 1) < 0.2) > 0.9


def test_systematic_resampling_is_low_variance_and_unbiased():
    rng = np.random.default_rng(0)
    w = np.array([0.5, 0.25, 0.125, 0.125])
    counts = np.bincount(systematic_resample(w, rng), minlength=4)
    assert np.all(np.abs(counts - w * 4) <= 1)
    idx = multinomial_resample(w, np.random.default_rng(1))
    assert idx.shape == (4,) and idx.max() < 4
    assert effective_sample_size(np.zeros(8)) == pytest.approx(8)
    assert effective_sample_size(np.array([0.0, -np.inf, -np.inf])) == pytest.approx(1)


@pytest.mark.parametrize("every_step,potential", [(True, "absolute"), (False, "absolute"), (False, "incremental")])
def test_steering_beats_rejection_at_equal_budget(every_step, potential):
    c = ParallelConstraint()
    m = 64
    params = SteeringParams(num_particles=m, beta=1.0, resample_every_step=every_step, potential=potential, seed=3)
    result = steer(toy_priors(), c.score, params)
    steer_frac = c.feasible_from_score(result.scores).mean()
    rej = rejection_sample(toy_priors(), c.score, c.feasible_from_score, budget_evaluations=result.num_evaluations,
                           seed=3)
    # Rejection keeps its feasible draws; compare like with like: the feasible fraction of what each returns.
    rej_frac = rej.accepted.mean()
    assert result.num_evaluations == rej.num_evaluations == m * (toy_priors()[0].num_steps + 1)
    assert steer_frac >= 3 * max(rej_frac, 1e-3), (steer_frac, rej_frac)
    assert c.feasible_from_score(result.scores[[result.best]])[0]


def test_steering_is_deterministic_under_a_seed():
    c = ParallelConstraint()
    a = steer(toy_priors(), c.score, SteeringParams(num_particles=16, beta=1.0, seed=5))
    b = steer(toy_priors(), c.score, SteeringParams(num_particles=16, beta=1.0, seed=5))
    for x, y in zip(a.segments, b.segments):
        torch.testing.assert_close(x, y)


def test_beta_zero_is_the_prior():
    # With β = 0 no particle is preferred: steering reduces to independent sampling.
    c = ParallelConstraint()
    r = steer(toy_priors(), c.score, SteeringParams(num_particles=256, beta=0.0, seed=1))
    assert not any(h.resampled for h in r.history)
    assert c.feasible_from_score(r.scores).mean() < 0.2


class _AttemptProblem:
    """A composition problem over the toy priors whose Γ scores everything infeasible (S = −10) until attempt
    ``feasible_from`` (each steering attempt scores T + 1 times), then the toy's own S."""

    def __init__(self, feasible_from: int, calls_per_attempt: int):
        self.priors, self.c = toy_priors(), ParallelConstraint()
        self.feasible_from, self.per, self.calls = feasible_from, calls_per_attempt, 0

    def scorer(self, x0s):
        attempt = self.calls // self.per
        self.calls += 1
        s = np.asarray(self.c.score(x0s), float)
        return s if attempt >= self.feasible_from else np.full(len(s), -10.0)

    def segments(self, x0s):
        return list(x0s), [None] * len(x0s)

    def evaluate(self, x0s):
        total = -np.asarray(self.c.score(x0s), float)
        return None, types.SimpleNamespace(total=total, particle_report=lambda i: {"total": float(total[i])})


@pytest.mark.parametrize("method", ["steering", "rejection"])
def test_an_infeasible_composition_is_composed_again_from_fresh_noise(method):
    from h2a_drake.steering.compose import ComposeParams, compose

    m, T, c = 64, toy_priors()[0].num_steps, ParallelConstraint()
    budget, per = m * (T + 1), T + 1  # Γ evaluations and scorer calls per attempt (rejection: batches of 64)
    params = ComposeParams(method=method, steering=SteeringParams(num_particles=m, beta=1.0, seed=3),
                           feasible_cost=c.tolerance_deg / c.scale_deg, restarts=2,
                           max_segment_evaluations=3 * budget * 2)
    out = compose(_AttemptProblem(feasible_from=1, calls_per_attempt=per), params)
    assert out.success and out.num_evaluations == 2 * budget and out.attempts == 2  # feasible second: stops there
    none = compose(_AttemptProblem(feasible_from=99, calls_per_attempt=per), params)
    assert not none.success and none.num_evaluations == 3 * budget  # every attempt spent, the best kept
    once = compose(_AttemptProblem(feasible_from=1, calls_per_attempt=per), dc.replace(params, restarts=0))
    assert not once.success and once.num_evaluations == budget
    if method == "steering":
        assert {h["attempt"] for h in out.history} == {0, 1}
    # No budget for another attempt (two toy priors: an attempt is 2 x budget segment samples): the first is kept.
    capped = dc.replace(params, max_segment_evaluations=2 * budget * 2 - 1)
    hurried = compose(_AttemptProblem(feasible_from=1, calls_per_attempt=per), capped)
    assert not hurried.success and hurried.num_evaluations == budget


@pytest.mark.parametrize("method", ["steering", "rejection"])
def test_no_further_attempt_starts_when_it_would_overrun_the_time_budget(method):
    from h2a_drake.steering.compose import ComposeParams, compose

    m, T, c = 64, toy_priors()[0].num_steps, ParallelConstraint()
    budget, per = m * (T + 1), T + 1
    params = ComposeParams(method=method, steering=SteeringParams(num_particles=m, beta=1.0, seed=3),
                           feasible_cost=c.tolerance_deg / c.scale_deg, restarts=2,
                           max_segment_evaluations=3 * budget * 2)
    never = _AttemptProblem(feasible_from=99, calls_per_attempt=per)
    free = compose(never, dc.replace(params, restart_time_budget_s=None))
    assert free.attempts == 3 and not free.stopped_for_time
    # A budget no second attempt fits in (any attempt takes some time): one attempt, and the result says why.
    never = _AttemptProblem(feasible_from=99, calls_per_attempt=per)
    hurried = compose(never, dc.replace(params, restart_time_budget_s=0.0))
    assert hurried.attempts == 1 and hurried.stopped_for_time and hurried.num_evaluations == budget
    # A feasible first attempt never restarts, whatever the budget.
    at_once = _AttemptProblem(feasible_from=0, calls_per_attempt=per)
    done = compose(at_once, dc.replace(params, restart_time_budget_s=0.0))
    assert done.success and done.attempts == 1 and not done.stopped_for_time


class _ThreadingProblem(_AttemptProblem):
    """... whose particles thread no opening (the aperture term misses wholly for all) in the first ``hopeless``
    scorer calls, then all thread; infeasible (S = −10) until then, the toy's S after."""

    def __init__(self, hopeless: int):
        super().__init__(feasible_from=0, calls_per_attempt=1)
        self.hopeless, self.last_scores = hopeless, None

    def scorer(self, x0s):
        s = np.asarray(self.c.score(x0s), float)
        threads = self.calls >= self.hopeless
        self.calls += 1
        self.last_scores = types.SimpleNamespace(terms={"aperture": np.full(len(s), 0.0 if threads else 1.0)})
        return s if threads else np.full(len(s), -10.0)


def test_steering_gives_up_an_attempt_in_which_no_particle_threads_and_composes_again():
    from h2a_drake.steering.compose import ComposeParams, compose

    m, T, c = 64, toy_priors()[0].num_steps, ParallelConstraint()
    k = 5
    budget = m * (T + 1)
    params = ComposeParams(steering=SteeringParams(num_particles=m, beta=1.0, seed=3), abandon_after=k,
                           feasible_cost=c.tolerance_deg / c.scale_deg, restarts=2,
                           max_segment_evaluations=3 * budget * 2, restart_time_budget_s=None)
    # The first attempt threads nothing by its k-th step: given up there, the next one composes.
    out = compose(_ThreadingProblem(hopeless=k), params)
    assert out.success and out.attempts == 2 and out.abandoned == 1
    assert out.num_evaluations == m * k + budget and {h["attempt"] for h in out.history} == {1}
    # Threading from the k-th step on: nothing is given up.
    kept = compose(_ThreadingProblem(hopeless=k - 1), params)
    assert kept.success and kept.attempts == 1 and kept.abandoned == 0 and kept.num_evaluations == budget
    # Never threading: the attempts before the last are given up, the last runs to its end.
    never = compose(_ThreadingProblem(hopeless=10 ** 6), params)
    assert not never.success and never.attempts == 3 and never.abandoned == 2
    assert never.num_evaluations == 2 * m * k + budget
    # No room for a whole attempt after this one (restarts, the Γ count or the time): it runs to its end.
    for rule in (dict(restarts=0), dict(max_segment_evaluations=(budget + m * k) * 2 - 1),
                 dict(restart_time_budget_s=0.0), dict(abandon_after=0)):
        alone = compose(_ThreadingProblem(hopeless=10 ** 6), dc.replace(params, **rule))
        assert alone.abandoned == 0 and alone.num_evaluations >= budget, rule
