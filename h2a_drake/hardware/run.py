"""Both ends in one process: a controller on the hardware station, the sim robot on the other end of LCM.

The two diagrams share one ``memq://`` LCM (:func:`~h2a_drake.hardware.lcm_bus.in_process_lcm`) and advance
in lockstep (:func:`~h2a_drake.hardware.lcm_bus.advance_lockstep`), so a run is deterministic and needs no
network. Success is judged on the sim robot's plant, which the controller never sees.

* :func:`run_privileged_over_lcm`: the privileged scripted solver's plan (ground truth of the seed's
  layout) streamed through the hardware station's ``arm.position`` / ``hand.command``.
* :func:`make_app_over_lcm` / :func:`run_trial_over_lcm`: the application's diagram
  (:func:`h2a_drake.app.MakeAppDiagram`) on the hardware station, as ``h2a run`` does on the sim station.
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np

from h2a_drake.config import Scenario
from h2a_drake.hardware.lcm_bus import advance_lockstep, in_process_lcm
from h2a_drake.hardware.station import hardware_backend, initialize_or_explain
from h2a_drake.tasks import get_task


@dc.dataclass
class LcmTrialResult:
    seed: int
    success: bool
    reason: str
    details: dict
    sim_time_s: float
    wall_time_s: float
    final_poses: dict  # object name -> 4x4 X_WO at the end, from the sim robot's plant
    watchdog: dict  # the watchdog's status at the end
    limiter_counts: dict  # periods in which each limit was active
    max_tracking_error_rad: float  # over the run, from the robot's status
    max_status_age_s: float  # over the run, as the watchdog saw it

    def to_json(self) -> dict:
        d = dc.asdict(self)
        d["final_poses"] = {k: np.asarray(v).tolist() for k, v in self.final_poses.items()}
        return d


def object_poses(plant, plant_context, scenario: Scenario) -> dict:
    """X_WO (4x4) of every scenario object's body in a plant context."""
    out = {}
    for placement in scenario.objects:
        body = plant.GetBodyByName("body", plant.GetModelInstanceByName(placement.name))
        out[placement.name] = body.EvalPoseInWorld(plant_context).GetAsMatrix4()
    return out


class _Monitor:
    """Per-step measurements of the controller side (tracking error, status age)."""

    def __init__(self, station, controller_simulator):
        self._station = station
        self._sim = controller_simulator
        self.max_error = 0.0
        self.max_age = 0.0

    def __call__(self, t):
        status = self._station.hardware.watchdog_status(self._sim.get_context())
        self.max_error = max(self.max_error, status.tracking_error_rad)
        if np.isfinite(status.status_age_s):
            self.max_age = max(self.max_age, status.status_age_s)


def script_controller(station, script):
    """The controller diagram of a scripted plan: its arm and hand trajectories into the station's inputs
    (as :func:`h2a_drake.solvers.motion_script.execute_script` drives the simulation station)."""
    from h2a_drake.solvers.motion_script import script_diagram

    diagram, t_end = script_diagram(station, script)
    diagram.set_name("controller")
    return diagram, t_end


def run_privileged_over_lcm(scenario: Scenario, seed: int, *, lcm=None, script=None, cameras: bool = False,
                            on_step=None, plan_kwargs: dict | None = None) -> LcmTrialResult:
    """The privileged solver's plan for (scenario, seed), executed through LCM against the sim robot.

    ``scenario`` has a ``!Hardware`` backend; the sim robot simulates it with ``seed``'s layout, and the plan
    is made from that layout's ground truth (or is ``script``). ``cameras`` also streams the images (not
    needed by the plan; they cost rendering). ``on_step(t, controller_simulator, robot_simulator)`` runs
    after every lockstep step (for fault injection). Raises PlanFailure if the plan cannot be made.
    """
    from h2a_drake.hardware.sim_robot import MakeSimRobot
    from h2a_drake.planning.ik import make_planning_model
    from h2a_drake.solvers.privileged import get_planner
    from h2a_drake.station import MakeStation
    from pydrake.systems.analysis import Simulator

    t0 = time.perf_counter()
    hw = hardware_backend(scenario)
    if not cameras:
        scenario = dc.replace(scenario, backend=dc.replace(hw, camera_wait_s=0.0))
    lcm = lcm if lcm is not None else in_process_lcm("privileged")
    robot = MakeSimRobot(scenario, seed, lcm=lcm, camera_period_s=None if cameras else 0.0)
    sim_station = robot.info.station
    if script is None:
        model = make_planning_model(scenario.robot.X_WBase.GetDeterministicValue())
        script = get_planner(scenario.task)(scenario, sim_station.info.X_WO, model,
                                            np.asarray(scenario.robot.q0, float), **(plan_kwargs or {}))
    station = MakeStation(scenario, seed, lcm=lcm)
    controller, t_end = script_controller(station, script)
    robot_sim, controller_sim = Simulator(robot), Simulator(controller)
    robot_sim.Initialize()  # publishes the first status, which the controller's initialisation waits for
    initialize_or_explain(controller_sim, station)
    monitor = _Monitor(station, controller_sim)

    def step(t):
        monitor(t)
        if on_step is not None:
            on_step(t, controller_sim, robot_sim)

    advance_lockstep([controller_sim, robot_sim], t_end, hw.command_period_s, step)
    plant = sim_station.GetSubsystemByName("plant")
    plant_context = plant.GetMyContextFromRoot(robot_sim.get_context())
    outcome = get_task(scenario.task).check_success(plant, plant_context, scenario)
    wd = station.hardware.watchdog_status(controller_sim.get_context())
    lim = station.hardware.limiter_status(controller_sim.get_context())
    return LcmTrialResult(
        seed=seed, success=outcome.success, reason=outcome.reason, details=outcome.details,
        sim_time_s=float(robot_sim.get_context().get_time()), wall_time_s=time.perf_counter() - t0,
        final_poses=object_poses(plant, plant_context, scenario),
        watchdog={"ok": wd.ok, "reason": wd.reason,
                  "fault_time_s": float(wd.fault_time_s) if np.isfinite(wd.fault_time_s) else None},
        limiter_counts=dict(lim.counts), max_tracking_error_rad=monitor.max_error,
        max_status_age_s=monitor.max_age)


# ------------------------------------------------------------------------------------------------------
# The application's diagram on the hardware station
# ------------------------------------------------------------------------------------------------------
PLANNING_STAGES = ("perception", "prior_sampler", "steering", "trajectory_optimizer")


def make_app_over_lcm(scenario: Scenario, seed: int, config, phases, priors, *, lcm=None, meshcat=None,
                      camera_period_s: float | None = None):
    """(sim robot, app diagram, app systems): :func:`h2a_drake.app.MakeAppDiagram` on the hardware station
    of ``scenario`` (``!Hardware`` backend), with the sim robot of ``seed`` on the other end of ``lcm``
    (default: a fresh in-process ``memq://``). ``meshcat`` shows the sim robot."""
    from h2a_drake.app import MakeAppDiagram
    from h2a_drake.hardware.sim_robot import MakeSimRobot
    from h2a_drake.station import MakeStation

    hardware_backend(scenario)
    lcm = lcm if lcm is not None else in_process_lcm("app")
    robot = MakeSimRobot(scenario, seed, lcm=lcm, meshcat=meshcat, camera_period_s=camera_period_s)
    station = MakeStation(scenario, seed, lcm=lcm)
    app, systems = MakeAppDiagram(station, scenario, _without_correction(dc.replace(config, seed=seed)), phases,
                                  priors)
    return robot, app, systems


def _without_correction(config):
    """``config`` without the in-hand correction: these loops stream the plan as planned (the LCM sim robot
    publishes its images once, at the start, by default; and on hardware the re-aiming would have to run
    while the robot holds, in real time), so the plan executes open loop, as before the correction."""
    return dc.replace(config, in_hand_correction=False)


def _plan(systems, root):
    """Runs the slow stages once, in pipeline order (as :func:`h2a_drake.app.run_trial`); (plan, composition,
    failure dict or None)."""
    for name in PLANNING_STAGES:
        system = systems[name]
        try:
            system.ExecuteForcedEvents(system.GetMyMutableContextFromRoot(root))
        except RuntimeError as e:
            return None, {}, {"stage": name, "reason": str(e).splitlines()[0]}
    steering = systems["steering"]
    composition = steering.GetOutputPort("composition").Eval(steering.GetMyContextFromRoot(root))
    kto = systems["trajectory_optimizer"]
    plan = kto.GetOutputPort("plan").Eval(kto.GetMyContextFromRoot(root))
    if not plan.success:
        return plan, composition, {"stage": "trajectory_optimizer", "phase": plan.failed_phase,
                                   "constraint": plan.failed_constraint, "reason": plan.reason,
                                   "composition_feasible": composition.get("feasible")}
    return plan, composition, None


def run_trial_over_lcm(scenario: Scenario, seed: int, config, *, phases=None, priors=None, lcm=None,
                       meshcat=None, camera_period_s: float = 3600.0):
    """:func:`h2a_drake.app.run_trial` through LCM: the app on the hardware station, the sim robot of ``seed``
    on the other end, lockstep, judged on the sim robot's plant. Returns an :class:`h2a_drake.app.RunResult`.

    The app perceives once, at the start: by default the sim robot publishes its images once, at t = 0
    (``camera_period_s`` longer than any trial); pass e.g. 0.1 to stream them (rendering costs time).
    """
    from pydrake.systems.analysis import Simulator

    from h2a_drake.app import RunResult, load_priors
    from h2a_drake.execution.plan import plan_from_phases

    if phases is None or priors is None:
        phases, priors = load_priors(config, scenario)
    config = dc.replace(config, seed=seed)
    hw = hardware_backend(scenario)
    robot, app, systems = make_app_over_lcm(scenario, seed, config, phases, priors, lcm=lcm, meshcat=meshcat,
                                            camera_period_s=camera_period_s)
    robot_sim, app_sim = Simulator(robot), Simulator(app)
    robot_sim.Initialize()
    initialize_or_explain(app_sim, systems["station"])
    root = app_sim.get_mutable_context()
    t0 = time.perf_counter()
    plan, composition, failure = _plan(systems, root)
    planning_time = time.perf_counter() - t0
    n_assemblies = int(composition.get("num_assemblies", 0))
    if failure is not None:
        return RunResult(scenario.task, scenario.variant, seed, config.method, False, failure, planning_time,
                         n_assemblies, 0.0, composition, {})
    duration = plan_from_phases(plan, scenario.robot.hand_open_width).duration
    if meshcat is not None:
        meshcat.StartRecording()
    advance_lockstep([app_sim, robot_sim], duration + config.settle_time_s, hw.command_period_s)
    if meshcat is not None:
        meshcat.StopRecording()
        meshcat.PublishRecording()
    plant = robot.info.station.GetSubsystemByName("plant")
    outcome = get_task(scenario.task).check_success(plant, plant.GetMyContextFromRoot(robot_sim.get_context()),
                                                    scenario)
    failure = None if outcome.success else {"stage": "execution", "reason": outcome.reason}
    wd = systems["station"].hardware.watchdog_status(root)
    details = dict(outcome.details, watchdog=wd.reason)
    return RunResult(scenario.task, scenario.variant, seed, config.method, outcome.success, failure, planning_time,
                     n_assemblies, float(robot_sim.get_context().get_time()), composition, details)


def run_app_on_hardware(scenario: Scenario, config, *, lcm=None, realtime_rate: float = 1.0,
                        progress=print) -> dict:
    """The app against whatever answers on the backend's LCM (a real Franka, or ``h2a sim-robot`` in another
    process), in real time. Nothing here can judge success (no ground truth): it returns what ran.

    Initialisation waits for the robot's status and images; planning then runs while the robot holds its
    last command (drake-franka-driver keeps it); the real-time clock restarts after planning, so the plan is
    streamed at its own pace, not caught up.
    """
    from pydrake.systems.analysis import Simulator

    from h2a_drake.app import MakeAppDiagram, load_priors
    from h2a_drake.execution.plan import plan_from_phases
    from h2a_drake.station import MakeStation

    hw = hardware_backend(scenario)
    phases, priors = load_priors(config, scenario)
    station = MakeStation(scenario, lcm=lcm)
    app, systems = MakeAppDiagram(station, scenario, _without_correction(config), phases, priors)
    simulator = Simulator(app)
    simulator.set_target_realtime_rate(realtime_rate)
    progress(f"waiting for the robot on {hw.lcm_url} (status {hw.status_wait_s} s, cameras {hw.camera_wait_s} s)")
    initialize_or_explain(simulator, station)
    root = simulator.get_mutable_context()
    t0 = time.perf_counter()
    plan, composition, failure = _plan(systems, root)
    planning_time = time.perf_counter() - t0
    if failure is not None:
        return {"executed": False, "failure": failure, "planning_wall_time_s": planning_time}
    execution = plan_from_phases(plan, scenario.robot.hand_open_width)
    progress(f"planned in {planning_time:.1f} s; executing {execution.duration:.1f} s: "
             + ", ".join(s.name for s in execution.segments))
    simulator.ResetStatistics()  # real time counts from here, not from before planning
    simulator.AdvanceTo(root.get_time() + execution.duration + config.settle_time_s)
    wd = station.hardware.watchdog_status(root)
    executor = systems["executor"]
    status = executor.GetOutputPort("status").Eval(executor.GetMyContextFromRoot(root))
    return {"executed": status.done and wd.ok, "executor_phase": status.phase, "watchdog": wd.reason,
            "planning_wall_time_s": planning_time, "sim_time_s": float(root.get_time()),
            "composition": {k: v for k, v in composition.items() if k != "steps"}}
