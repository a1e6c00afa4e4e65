"""Hardware subcommands: ``sim-robot`` (the simulation speaking only the robot's LCM messages),
``hardware-privileged`` and ``hardware-run`` (a controller on the hardware station).

The controllers talk to whatever answers on the LCM: a real Franka (drake-franka-driver and its hand
driver, image publishers) or ``h2a sim-robot`` in another process, in real time. With ``--in-process``
they run against a sim robot in this process instead, over an in-memory ``memq://`` LCM in lockstep
(deterministic, faster than real time, judged on the simulation's ground truth).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from h2a_drake.commands._common import add_scenario_args, start_meshcat
from h2a_drake.errors import H2AError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("sim-robot", help="simulate the robot cell, speaking only its LCM messages")
    add_scenario_args(p)
    p.add_argument("--lcm", metavar="URL", default=None, help="LCM URL (default: the scenario backend's lcm_url)")
    p.add_argument("--duration", type=float, default=math.inf, help="seconds of (real) time to run (default: until Ctrl-C)")
    p.add_argument("--no-cameras", action="store_true", help="publish no images (saves rendering)")
    p.add_argument("--meshcat", action="store_true", help="show the simulation in Meshcat")
    p.set_defaults(func=_run_sim_robot)

    p = subparsers.add_parser("hardware-privileged",
                              help="stream the privileged plan of a seed's layout through the hardware station")
    add_scenario_args(p)
    p.add_argument("--lcm", metavar="URL", default=None, help="LCM URL (default: the scenario backend's lcm_url)")
    p.add_argument("--in-process", action="store_true", help="against a sim robot in this process (memq://, lockstep)")
    p.add_argument("--json", type=Path, metavar="OUT")
    p.set_defaults(func=_run_hardware_privileged)

    p = subparsers.add_parser("hardware-run", help="run the app diagram on the hardware station")
    add_scenario_args(p)
    p.add_argument("--lcm", metavar="URL", default=None, help="LCM URL (default: the scenario backend's lcm_url)")
    p.add_argument("--in-process", action="store_true", help="against a sim robot in this process (memq://, lockstep)")
    p.add_argument("--method", choices=("steering", "rejection"), default="steering")
    p.add_argument("--particles", type=int, default=64, help="particles M (default 64)")
    p.add_argument("--priors", type=Path, default=None, help="priors folder (default models/priors)")
    p.add_argument("--json", type=Path, metavar="OUT")
    p.set_defaults(func=_run_hardware_run)


def _load(args):
    from h2a_drake.config import load_scenario
    from h2a_drake.hardware.station import hardware_backend

    scenario = load_scenario(args.file, args.name)
    hardware_backend(scenario, where=f"{args.file}:{args.name}")
    return scenario


def _lcm(args, scenario):
    from h2a_drake.hardware.lcm_bus import make_lcm

    return make_lcm(args.lcm or scenario.backend.lcm_url)


def _run_sim_robot(args: argparse.Namespace) -> int:
    from pydrake.systems.analysis import Simulator

    from h2a_drake.hardware.sim_robot import MakeSimRobot

    if not args.duration > 0:
        raise H2AError(f"--duration must be > 0, got {args.duration}")
    scenario = _load(args)
    lcm = _lcm(args, scenario)
    meshcat = start_meshcat() if args.meshcat else None
    robot = MakeSimRobot(scenario, args.seed, lcm=lcm, meshcat=meshcat,
                         camera_period_s=0.0 if args.no_cameras else None)
    hw = scenario.backend
    print(f"sim robot {scenario.task}/{scenario.variant} seed {args.seed} on {args.lcm or hw.lcm_url}: "
          f"status on {hw.arm_status_channel}/{hw.hand_status_channel}, commands on "
          f"{hw.arm_command_channel}/{hw.hand_command_channel}, images: "
          f"{', '.join(robot.info.published_cameras) or 'none'}", flush=True)
    simulator = Simulator(robot)
    simulator.set_target_realtime_rate(1.0)
    simulator.Initialize()
    simulator.AdvanceTo(args.duration)
    print(f"sim robot stopped at t = {simulator.get_context().get_time():.2f} s")
    return 0


def _run_hardware_privileged(args: argparse.Namespace) -> int:
    from h2a_drake.io import write_json_atomic
    from h2a_drake.solvers.motion_script import PlanFailure

    scenario = _load(args)
    try:
        if args.in_process:
            from h2a_drake.hardware.run import run_privileged_over_lcm

            result = run_privileged_over_lcm(scenario, args.seed).to_json()
            result.pop("final_poses")
        else:
            result = _privileged_real_time(scenario, args.seed, _lcm(args, scenario))
    except PlanFailure as e:
        raise H2AError(f"the privileged plan failed: {e}") from None
    print(json.dumps(result, indent=2, default=str))
    if args.json:
        write_json_atomic(args.json, result)
    return 0 if result.get("success", result.get("executed")) else 1


def _privileged_real_time(scenario, seed: int, lcm) -> dict:
    """The privileged plan of ``seed``'s layout against the robot on ``lcm`` in real time (not judged: only a
    sim robot of the same seed actually has that layout)."""
    import numpy as np
    from pydrake.systems.analysis import Simulator

    from h2a_drake.hardware.run import script_controller
    from h2a_drake.hardware.station import initialize_or_explain
    from h2a_drake.planning.ik import make_planning_model
    from h2a_drake.solvers.privileged import get_planner
    from h2a_drake.station import MakeStation
    from h2a_drake.tasks import get_task

    X_WO = get_task(scenario.task).sample_object_poses(scenario, seed)
    model = make_planning_model(scenario.robot.X_WBase.GetDeterministicValue())
    script = get_planner(scenario.task)(scenario, X_WO, model, np.asarray(scenario.robot.q0, float))
    station = MakeStation(scenario, seed, lcm=lcm)
    controller, t_end = script_controller(station, script)
    simulator = Simulator(controller)
    simulator.set_target_realtime_rate(1.0)
    print(f"waiting for the robot on {scenario.backend.lcm_url} ...", flush=True)
    initialize_or_explain(simulator, station)
    simulator.AdvanceTo(t_end)
    wd = station.hardware.watchdog_status(simulator.get_context())
    return {"seed": seed, "executed": wd.ok, "watchdog": wd.reason, "sim_time_s": t_end}


def _run_hardware_run(args: argparse.Namespace) -> int:
    from h2a_drake.app import PRIORS_DIR, AppConfig
    from h2a_drake.io import write_json_atomic

    if args.particles < 1:
        raise H2AError("--particles must be >= 1")
    scenario = _load(args)
    config = AppConfig(method=args.method, num_particles=args.particles, priors_dir=args.priors or PRIORS_DIR,
                       seed=args.seed)
    if args.in_process:
        from h2a_drake.hardware.run import run_trial_over_lcm

        out = run_trial_over_lcm(scenario, args.seed, config).to_json()
        ok = out["success"]
    else:
        from h2a_drake.hardware.run import run_app_on_hardware

        out = run_app_on_hardware(scenario, config, lcm=_lcm(args, scenario))
        ok = out["executed"]
    print(json.dumps(out, indent=2, default=str))
    if args.json:
        write_json_atomic(args.json, out)
    return 0 if ok else 1
