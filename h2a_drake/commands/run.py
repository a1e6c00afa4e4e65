"""``h2a run`` (one trial of the whole diagram) and ``h2a eval`` (many, with the paper's Tab. 1)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from h2a_drake.commands._common import add_scenario_args, parse_seeds, start_meshcat
from h2a_drake.errors import H2AError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("run", help="run the app diagram once: perception, priors, steering, planning, execution")
    add_scenario_args(p)
    p.add_argument("--method", choices=("steering", "rejection"), default="steering")
    p.add_argument("--particles", type=int, default=64, help="particles M (default 64)")
    p.add_argument("--beta", type=float, default=5.0, help="steering temperature β (default 5)")
    p.add_argument("--priors", type=Path, default=None, help="priors folder (default models/priors)")
    p.add_argument("--json", type=Path, metavar="OUT")
    p.add_argument("--mcap", type=Path, metavar="OUT", help="record an MCAP run log (foxglove schemas)")
    p.add_argument("--html", type=Path, metavar="OUT", help="write the Meshcat replay as HTML")
    p.add_argument("--meshcat", action="store_true", help="serve Meshcat while running")
    _add_open_loop(p)
    p.set_defaults(func=_run_run)

    p = subparsers.add_parser("eval", help="trials over scenarios, variants, seeds and methods; Tab. 1 and throughput")
    p.add_argument("--scenarios", required=True, help="FILE[,FILE...] of diagrams/*.scenarios.yaml")
    p.add_argument("--names", default="S1,S2,OOD")
    p.add_argument("--seeds", default="0-9")
    p.add_argument("--methods", default="steering,rejection")
    p.add_argument("--particles", type=int, default=64)
    p.add_argument("--priors", type=Path, default=None)
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--jobs", type=int, default=None, help="processes (default: all cores), each trial in one of its own; 1: in this process")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run trials as Ray tasks: an existing cluster's ADDRESS, auto, or local (a Ray instance on "
                        "127.0.0.1 for this run); needs pip install .[ray]")
    p.add_argument("--resume", action="store_true",
                   help="keep the trials already in DIR/trials.partial.jsonl (an interrupted eval) and run the rest")
    _add_open_loop(p)
    p.set_defaults(func=_run_eval)


def _add_open_loop(p: argparse.ArgumentParser) -> None:
    p.add_argument("--open-loop", action="store_true",
                   help="execute the plan as planned: no look at the held tool before it is used (no in-hand correction)")


def _config(args, method: str):
    from h2a_drake.app import PRIORS_DIR, AppConfig

    if args.particles < 1:
        raise H2AError("--particles must be >= 1")
    return AppConfig(method=method, num_particles=args.particles, beta=getattr(args, "beta", 5.0),
                     priors_dir=args.priors or PRIORS_DIR, in_hand_correction=not args.open_loop)


def _run_run(args: argparse.Namespace) -> int:
    from h2a_drake.app import load_priors, run_trial
    from h2a_drake.config import load_scenario, require_sim_backend
    from h2a_drake.io import write_json_atomic, write_text_atomic

    scenario = load_scenario(args.file, args.name)
    require_sim_backend(scenario, "h2a run", "h2a hardware-run")
    config = _config(args, args.method)
    phases, priors = load_priors(config, scenario)
    meshcat = None
    if args.meshcat or args.html:
        if args.meshcat:
            meshcat = start_meshcat()
        else:
            from pydrake.geometry import Meshcat

            meshcat = Meshcat()
    result = run_trial(scenario, args.seed, config, meshcat=meshcat, mcap_path=args.mcap, phases=phases,
                       priors=priors)
    out = result.to_json()
    brief = brief_result(out)
    print(json.dumps(brief, indent=2))
    if args.json:
        write_json_atomic(args.json, brief | {"composition": out["composition"], "details": out["details"]})
    if args.html and meshcat is not None:
        write_text_atomic(args.html, meshcat.StaticHtml())
    return 0 if result.success else 1


def brief_result(out: dict) -> dict:
    """The lines of a trial (:meth:`h2a_drake.app.RunResult.to_json`) that ``h2a run`` and ``h2a demo`` print:
    the outcome, the planning figures, and what each look at a held tool found and did
    (:mod:`h2a_drake.systems.in_hand_correction`)."""
    brief = {k: out[k] for k in ("task", "variant", "seed", "method", "success", "failure_reason",
                                 "planning_wall_time_s", "num_assemblies", "sim_time_s")}
    brief["in_hand_corrections"] = [
        {k: r[k] for k in ("tool", "corrected", "reason", "correction_cm", "correction_deg") if k in r}
        for r in (out.get("composition") or {}).get("in_hand_corrections", [])]
    return brief


def _eval_one(job) -> dict:
    file, name, seed, method, particles, priors, correction = job
    import torch

    torch.set_num_threads(1)
    from h2a_drake.app import PRIORS_DIR, AppConfig, run_trial
    from h2a_drake.config import load_scenario

    scenario = load_scenario(file, name)
    config = AppConfig(method=method, num_particles=particles, priors_dir=Path(priors) if priors else PRIORS_DIR,
                       in_hand_correction=correction)
    failed = lambda stage, reason: {  # noqa: E731
        "task": scenario.task, "variant": name, "seed": seed, "method": method, "success": False,
        "failure_reason": {"stage": stage, "reason": reason}, "planning_wall_time_s": 0.0, "num_assemblies": 0,
        "sim_time_s": 0.0, "file": str(file)}
    try:
        return run_trial(scenario, seed, config).to_json() | {"file": str(file)}
    except H2AError as e:
        return failed("setup", str(e))
    except Exception as e:  # one broken trial is recorded, not the end of a long evaluation
        import traceback

        where = traceback.extract_tb(e.__traceback__)[-1]
        return failed("error", f"{type(e).__name__}: {e} ({Path(where.filename).name}:{where.lineno})")


def _eval_crashed(job, exitcode) -> dict:
    """The record of a trial whose process died (``h2a eval`` runs each trial in a process of its own)."""
    from h2a_drake.config import load_scenario
    from h2a_drake.parallel import _exit_text

    file, name, seed, method = job[:4]
    return {"task": load_scenario(file, name).task, "variant": name, "seed": seed, "method": method,
            "success": False, "failure_reason": {"stage": "error", "reason": f"the trial's process died, "
                                                 f"{_exit_text(exitcode)}"},
            "planning_wall_time_s": 0.0, "num_assemblies": 0, "sim_time_s": 0.0, "file": str(file)}


def _job_key(file, name, seed, method) -> tuple:
    return (Path(file).name, str(name), int(seed), str(method))


def _run_eval(args: argparse.Namespace) -> int:
    from h2a_drake.app import load_priors
    from h2a_drake.config import load_scenario, require_sim_backend
    from h2a_drake.evaluation import write_report
    from h2a_drake.parallel import map_jobs

    files = [Path(f) for f in args.scenarios.split(",") if f]
    names = [n for n in args.names.split(",") if n]
    methods = [m for m in args.methods.split(",") if m]
    for m in methods:
        if m not in ("steering", "rejection"):
            raise H2AError(f"unknown method {m!r} (steering, rejection)")
    seeds = parse_seeds(args.seeds)
    jobs = []
    for f in files:
        for n in names:
            scenario = load_scenario(f, n)  # fails early on a bad file or name
            require_sim_backend(scenario, "h2a eval", "h2a hardware-run per trial")
            load_priors(_config(args, methods[0]), scenario)  # and on a missing prior
            for s in seeds:
                for m in methods:
                    jobs.append((str(f), n, s, m, args.particles, str(args.priors) if args.priors else None,
                                 not args.open_loop))
    args.out.mkdir(parents=True, exist_ok=True)
    partial = args.out / "trials.partial.jsonl"
    kept = {}
    if args.resume and partial.is_file():
        for line in partial.read_text().splitlines():
            try:
                r = json.loads(line)
                kept[_job_key(r["file"], r["variant"], r["seed"], r["method"])] = r
            except (json.JSONDecodeError, KeyError):
                continue  # a line cut short by the interruption
    elif partial.exists():
        partial.unlink()
    todo = [j for j in jobs if _job_key(*j[:4]) not in kept]
    if kept:
        print(f"resuming: {len(jobs) - len(todo)} of {len(jobs)} trials already in {partial}", file=sys.stderr)
    with open(partial, "a") as log:
        def record(_, result):  # each finished trial survives an interruption
            log.write(json.dumps(result) + "\n")
            log.flush()

        # Over processes, each trial gets one of its own: a trial whose process dies (a C++ abort in Drake) is
        # recorded as such and the others go on. --jobs 1 runs them here, one after the other (a crash ends
        # the evaluation; --resume continues it).
        fresh = map_jobs(_eval_one, todo, workers=args.jobs, ray=args.ray, desc="eval", unit="trial",
                         on_result=record, isolate=not args.ray and args.jobs != 1, on_crash=_eval_crashed)
    done = {_job_key(*j[:4]): r for j, r in zip(todo, fresh)} | kept
    results = [done[_job_key(*j[:4])] for j in jobs]
    paths = write_report(results, args.out)
    partial.unlink()
    print(Path(paths["table"]).read_text())
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0
