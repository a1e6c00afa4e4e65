"""Simulation subcommands: ``models prepare``, ``scene``, ``solve-privileged`` and ``demo``."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from h2a_drake.commands._common import add_scenario_args, parse_seeds, start_meshcat
from h2a_drake.errors import H2AError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("models", help="prepare robot and object models")
    sub = p.add_subparsers(dest="models_command", metavar="ACTION", required=True)
    prep = sub.add_parser("prepare", help="convert example-robot-data's Panda for Drake and generate the objects")
    prep.add_argument("--force", action="store_true", help="rebuild even when up to date")
    prep.set_defaults(func=_run_models_prepare)

    p = subparsers.add_parser("scene", help="build a scenario's station and show it in Meshcat")
    add_scenario_args(p)
    p.add_argument("--html", type=Path, metavar="OUT", help="write a self-contained HTML snapshot and exit")
    p.add_argument("--duration", type=float, default=0.0, help="also simulate this many seconds, holding the arm")
    p.set_defaults(func=_run_scene)

    p = subparsers.add_parser("solve-privileged", help="solve trials with ground truth and scripted motions")
    add_scenario_args(p, seed=False)
    p.add_argument("--seeds", default="0", help="seeds, e.g. 0-19 (default 0)")
    p.add_argument("--json", type=Path, metavar="OUT", help="write {trials: [...], success_rate} here")
    p.add_argument("--jobs", type=int, default=1, help="trials in parallel (processes; default 1)")
    p.add_argument("--meshcat", action="store_true", help="show the (first) trial in Meshcat")
    p.add_argument("--html", type=Path, metavar="OUT", help="write the first trial's Meshcat replay as HTML")
    p.set_defaults(func=_run_solve_privileged)

    p = subparsers.add_parser("demo", help="the main job: what `make demo` runs")
    p.add_argument("--html", type=Path, default=Path("out/demo.html"), metavar="OUT",
                   help="where to write the Meshcat replay (default out/demo.html)")
    p.add_argument("--seed", type=int, default=0, help="trial seed (default 0)")
    p.set_defaults(func=_run_demo)


def _run_models_prepare(args: argparse.Namespace) -> int:
    from h2a_drake.assets.objects import object_names, prepare_objects
    from h2a_drake.robots.panda import prepare_panda
    from h2a_drake.robots.tiago import prepare_tiago

    t0 = time.perf_counter()
    panda_dir = prepare_panda(force=args.force)
    tiago_dir = prepare_tiago(force=args.force)
    objects_dir = prepare_objects(force=args.force)
    print(f"models ready in {time.perf_counter() - t0:.1f} s: {panda_dir} ; {tiago_dir} ; "
          f"{len(object_names())} objects in {objects_dir}")
    return 0


def _run_scene(args: argparse.Namespace) -> int:
    import numpy as np
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from h2a_drake import ports
    from h2a_drake.config import load_scenario, require_sim_backend
    from h2a_drake.station import MakeStation

    scenario = load_scenario(args.file, args.name)
    require_sim_backend(scenario, "h2a scene", "h2a sim-robot with the simulated scenario")
    meshcat = start_meshcat()
    t0 = time.perf_counter()
    station = MakeStation(scenario, args.seed, meshcat=meshcat)
    builder = DiagramBuilder()
    builder.AddSystem(station)
    arm = builder.AddSystem(ConstantVectorSource(np.asarray(scenario.robot.q0, float)))
    hand = builder.AddSystem(ConstantVectorSource([scenario.robot.hand_open_width]))
    builder.Connect(arm.get_output_port(), station.GetInputPort(ports.ARM_POSITION))
    builder.Connect(hand.get_output_port(), station.GetInputPort(ports.HAND_COMMAND))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    print(f"{scenario.task}/{scenario.variant} seed {args.seed}: station built in {time.perf_counter() - t0:.2f} s; "
          f"objects: " + ", ".join(f"{k}@({v.translation()[0]:.3f},{v.translation()[1]:.3f})"
                                   for k, v in station.info.X_WO.items()))
    if args.duration > 0:
        meshcat.StartRecording()
        simulator.AdvanceTo(args.duration)
        meshcat.StopRecording()
        meshcat.PublishRecording()
    else:
        diagram.ForcedPublish(simulator.get_context())
    if args.html:
        from h2a_drake.io import write_text_atomic

        write_text_atomic(args.html, meshcat.StaticHtml())
        print(f"wrote {args.html}")
        return 0
    if sys.stdin is not None and sys.stdin.isatty():
        input("Press Enter to exit.")
    return 0


def _trial(job):
    """A worker process's trial; the scenario travels as (file, name): pydrake schema objects do not pickle."""
    file, name, seed = job
    from h2a_drake.config import load_scenario
    from h2a_drake.solvers.privileged import run_privileged_trial

    return run_privileged_trial(load_scenario(file, name), seed).to_json()


def solve_privileged(scenario, seeds: list[int], *, jobs: int = 1, meshcat=None, html: Path | None = None,
                     progress: bool = True, source: tuple[str, str] | None = None) -> dict:
    """Runs the privileged solver on every seed; returns the JSON-able summary."""
    from tqdm import tqdm

    from h2a_drake.solvers.privileged import run_privileged_trial

    trials = []
    todo = list(seeds)
    bar = tqdm(total=len(todo), desc=f"{scenario.task}/{scenario.variant}", unit="trial", disable=not progress,
               file=sys.stderr)
    if meshcat is not None or html is not None:
        if meshcat is None:
            from pydrake.geometry import Meshcat

            meshcat = Meshcat()
        first = todo.pop(0)
        trials.append(run_privileged_trial(scenario, first, meshcat=meshcat).to_json())
        bar.update(1)
        if html is not None:
            from h2a_drake.io import write_text_atomic

            write_text_atomic(html, meshcat.StaticHtml())
    if jobs > 1 and todo and source is not None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("fork")) as pool:
            for result in pool.map(_trial, [(str(source[0]), source[1], s) for s in todo]):
                trials.append(result)
                bar.update(1)
    else:
        for seed in todo:
            trials.append(run_privileged_trial(scenario, seed).to_json())
            bar.update(1)
    bar.close()
    trials.sort(key=lambda t: t["seed"])
    rate = sum(t["success"] for t in trials) / len(trials)
    return {"task": scenario.task, "variant": scenario.variant, "method": "privileged",
            "trials": trials, "success_rate": rate}


def _run_solve_privileged(args: argparse.Namespace) -> int:
    from h2a_drake.config import load_scenario
    from h2a_drake.io import write_json_atomic

    scenario = load_scenario(args.file, args.name)
    seeds = parse_seeds(args.seeds)
    if args.jobs < 1:
        raise H2AError("--jobs must be >= 1")
    meshcat = start_meshcat() if args.meshcat else None
    summary = solve_privileged(scenario, seeds, jobs=args.jobs, meshcat=meshcat, html=args.html,
                               source=(str(args.file), args.name))
    for t in summary["trials"]:
        print(f"seed {t['seed']:3d}: {'success' if t['success'] else 'FAIL   '} {t['reason']}  "
              f"(sim {t['sim_time_s']:.1f} s, wall {t['wall_time_s']:.1f} s)")
    print(f"{summary['task']}/{summary['variant']}: success rate {summary['success_rate']:.2f} "
          f"over {len(summary['trials'])} trials")
    if args.json:
        write_json_atomic(args.json, summary)
        print(f"wrote {args.json}")
    return 0


def _run_demo(args: argparse.Namespace) -> int:
    """The whole diagram on PourInBowl S1 (``h2a run`` with Meshcat): perceive, steer the shipped priors,
    plan, execute; served live in Meshcat and written as a self-contained replay."""
    from h2a_drake.app import AppConfig, load_priors, run_trial
    from h2a_drake.config import load_scenario
    from h2a_drake.io import write_text_atomic
    from h2a_drake.paths import DIAGRAMS_DIR

    scenario = load_scenario(DIAGRAMS_DIR / "pour_in_bowl.scenarios.yaml", "S1")
    config = AppConfig(seed=args.seed)
    phases, priors = load_priors(config, scenario)
    meshcat = start_meshcat()
    result = run_trial(scenario, args.seed, config, meshcat=meshcat, phases=phases, priors=priors)
    out = result.to_json()
    from h2a_drake.commands.run import brief_result

    print(json.dumps(brief_result(out), indent=2))
    write_text_atomic(args.html, meshcat.StaticHtml())
    print(f"replay written to {args.html} (open it in a browser)")
    return 0 if result.success else 1