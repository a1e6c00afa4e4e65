"""Composition speed on the tasks' own scenes: ``python -m benchmarks.bench_compose [--cases FILE:NAME:SEED,...]
[--repeats R]``.

For each case the app's perception and prior sampler run on the station's cameras, and the Steering system's
own composition problem (:meth:`h2a_drake.systems.steering.Steering.problem`) is taken from the diagram. Then,
timed: one steering attempt of the shipped config (Alg. 3: M particles, T reverse steps, Γ + S at each step),
the share of it spent in Γ + S (every call timed), and Γ + S alone on the attempt's own inputs replayed
``--repeats`` times (the median call). Printed per case, with how many attempts fit the composition's restart
time budget (:attr:`h2a_drake.steering.compose.ComposeParams.restart_time_budget_s`: a further attempt starts
only while the attempts so far plus one more of their mean stay within it).

Why: an infeasible composition is composed again from fresh noise while the budget allows; where an attempt
took over half the budget, the hang's trials had one (session 13: 3 of its 7 failures). Nothing is checked
against the simulator here; figures depend on the machine and on what else runs on it (run it alone).
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import sys
import time
from pathlib import Path

import numpy as np

from h2a_drake.paths import REPO_ROOT

DEFAULT_CASES = ("hang_mug_tree:S2:102", "pour_in_bowl:S1:101", "prepare_table:S2:100")


def composition_problem(scenario_file: Path, name: str, seed: int):
    """(problem, steering params) of one trial, as the app's Steering system would compose it."""
    from pydrake.systems.analysis import Simulator

    from h2a_drake.app import AppConfig, MakeAppDiagram, config_for_robot, load_priors
    from h2a_drake.config import load_scenario
    from h2a_drake.station import MakeStation

    sc = load_scenario(scenario_file, name)
    config = config_for_robot(AppConfig(), sc)
    phases, priors = load_priors(config, sc)
    config = dc.replace(config, seed=seed)
    diagram, systems = MakeAppDiagram(MakeStation(sc, seed), sc, config, phases, priors)
    sim = Simulator(diagram)
    root = sim.get_mutable_context()
    sim.Initialize()
    for n in ("perception", "prior_sampler"):
        s = systems[n]
        s.ExecuteForcedEvents(s.GetMyMutableContextFromRoot(root))
    steering = systems["steering"]
    problem = steering.problem(steering.GetMyContextFromRoot(root))
    params = steering.compose_params
    return problem, dc.replace(params.steering, seed=seed), params


def bench_case(scenario_file: Path, name: str, seed: int, repeats: int) -> dict:
    from h2a_drake.steering.smc import steer

    problem, steering, compose_params = composition_problem(scenario_file, name, seed)
    calls, inputs = [], []

    def timed(xs):
        t = time.perf_counter()
        s = problem.scorer(xs)
        calls.append(time.perf_counter() - t)
        inputs.append([x.clone() for x in xs])
        return s

    t0 = time.perf_counter()
    steer(problem.priors, timed, steering)
    attempt = time.perf_counter() - t0
    replay = []
    for _ in range(repeats):
        for xs in inputs:
            t = time.perf_counter()
            problem.scorer(xs)
            replay.append(time.perf_counter() - t)
    budget = compose_params.restart_time_budget_s
    fits = 1
    while budget is not None and (fits + 1) * attempt <= budget and fits <= compose_params.restarts:
        fits += 1
    return {"attempt_s": attempt, "gamma_s": float(np.sum(calls)), "calls": len(calls),
            "call_median_s": float(np.median(replay)), "particles": steering.num_particles,
            "phases": len(problem.phases), "fits": fits, "budget_s": budget}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=",".join(DEFAULT_CASES),
                    help="comma-separated FILE:NAME:SEED, FILE a diagrams/<FILE>.scenarios.yaml stem or a path")
    ap.add_argument("--repeats", type=int, default=2, help="replays of the attempt's Γ + S calls")
    args = ap.parse_args(argv)
    for case in args.cases.split(","):
        try:
            file, name, seed = case.rsplit(":", 2)
            seed = int(seed)
        except ValueError:
            print(f"error: a case is FILE:NAME:SEED, got {case!r}", file=sys.stderr)
            return 2
        path = Path(file)
        if not path.suffix:
            path = REPO_ROOT / "diagrams" / f"{file}.scenarios.yaml"
        r = bench_case(path, name, seed, max(args.repeats, 1))
        budget = "no time budget" if r["budget_s"] is None else f"{r['fits']} fit its {r['budget_s']:.0f} s budget"
        print(f"[compose] {path.stem.replace('.scenarios', '')} {name} seed {seed}: one steering attempt "
              f"({r['particles']} particles, {r['phases']} phases, {r['calls']} Γ + S calls) {r['attempt_s']:.2f} s, "
              f"{100 * r['gamma_s'] / r['attempt_s']:.0f} % in Γ + S; Γ + S {r['call_median_s']:.3f} s a call "
              f"(median of {r['calls'] * max(args.repeats, 1)} replayed); attempts: {budget}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
