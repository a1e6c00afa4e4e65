"""``MakeAppDiagram``: station → PointCloudPerception → PriorSampler → Steering → KinematicTrajectoryOptimizer →
InHandCorrection → Executor → station, and :func:`run_trial`, which runs it once (``h2a run``).

The slow stages run once per plan in forced unrestricted updates, in pipeline order, at the start of the
trial; then the simulator advances while the Executor streams the plan to the station. In the hold before
each object–object segment the task names, the InHandCorrection's event is forced too
(:func:`execute_with_corrections`): it measures the held tool with the cameras and re-aims the rest of the
plan by where the tool sits in the hand. The app's systems read only the station's non-``sim.`` ports; the
``sim.`` ports are used after the trial by the task's success predicate.
"""

from __future__ import annotations

import dataclasses as dc
import time
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from h2a_drake import ports
from h2a_drake.config import Scenario
from h2a_drake.errors import H2AError
from h2a_drake.paths import MODELS_DIR
from h2a_drake.planning.trajopt import TrajOptParams
from h2a_drake.steering.compose import ComposeParams, InteractionPhase
from h2a_drake.steering.smc import SteeringParams
from h2a_drake.tasks import get_task
from h2a_drake.tasks.base import PhaseType

PRIORS_DIR = MODELS_DIR / "priors"


@dc.dataclass
class AppConfig:
    method: str = "steering"  # or "rejection"
    num_particles: int = 64
    beta: float = 5.0
    seed: int = 0
    hand: str = "panda"
    priors_dir: Path = PRIORS_DIR
    settle_time_s: float = 3.0
    #: A scene still moving after ``settle_time_s`` (the predicate's ``still_moving``: a mug swinging on its
    #: branch, a stack rocking) is watched this much longer, polled every ``REST_POLL_S``, before it is judged.
    rest_timeout_s: float = 6.0
    velocity_scale: float = 0.35
    acceleration_scale: float = 0.3
    #: Look at a held tool again before each object–object segment and re-aim the rest of the plan by where
    #: it sits in the hand (:mod:`h2a_drake.systems.in_hand_correction`).
    in_hand_correction: bool = True


def config_for_robot(config: AppConfig, scenario: Scenario) -> AppConfig:
    """``config`` with the hand of the scenario's robot: a TIAGo scenario uses the wide gripper's grasp prior
    (``wide_agent_object``) where ``config.hand`` is left at the Panda's; the object–object priors are the
    same files for every robot."""
    from h2a_drake.robots.kinds import hand_of

    hand = hand_of(scenario.robot.kind)
    if config.hand == "panda" and hand != "panda":
        return dc.replace(config, hand=hand)
    return config


def prior_path(config: AppConfig, task: str, phase) -> Path:
    """Where the prior of a skeleton phase lives: the hand's grasp prior, or the task phase's skill."""
    name = f"{config.hand}_agent_object" if phase.type == PhaseType.AGENT_OBJECT else f"{task}_{phase.name}"
    return Path(config.priors_dir) / name


def load_priors(config: AppConfig, scenario: Scenario):
    """(interaction phases, loaded priors) of the scenario's task skeleton; one clear line if one is missing."""
    from h2a_drake.priors.checkpoint import load_prior

    config = config_for_robot(config, scenario)
    task = get_task(scenario.task)
    phases, priors = [], []
    for ph in task.skeleton:
        if ph.type == PhaseType.FREE:
            continue
        path = prior_path(config, scenario.task, ph)
        if not (path / "prior.json").is_file():
            raise H2AError(f"missing prior checkpoint for phase {ph.name!r} of {scenario.task}: {path}/prior.json "
                           f"(train it with `h2a train`, see models/priors/README.md)")
        if ph.type == PhaseType.AGENT_OBJECT:
            prior = load_prior(path / "prior", kind="agent_object", hand=config.hand)
            phases.append(InteractionPhase(ph.name, "agent_object", ph.objects[0],
                                           opening_clearance=task.opening_clearance(scenario).get(ph.name, 0.0)))
        else:
            prior = load_prior(path / "prior", kind="object_object")
            phases.append(InteractionPhase(ph.name, "object_object", ph.objects[0], ph.objects[1],
                                           aperture=task.apertures(scenario).get(ph.name),
                                           pour_tilt_deg=task.pour_tilts(scenario).get(ph.name)))
        priors.append(prior)
    return phases, priors


def MakeAppDiagram(station, scenario: Scenario, config: AppConfig, phases, priors, *, meshcat=None, mcap_log=None):
    """The one diagram. Returns (diagram, systems dict)."""
    from h2a_drake.execution.plan import ExecutionPlan  # noqa: F401  (port type)
    from h2a_drake.systems.executor import Executor, ExecutorParams
    from h2a_drake.systems.kinematic_trajectory_optimizer import (
        KinematicTrajectoryOptimizer,
        KinematicTrajectoryOptimizerParams,
    )
    from h2a_drake.systems.point_cloud_perception import PointCloudPerception, PointCloudPerceptionParams
    from h2a_drake.systems.prior_sampler import PriorSampler
    from h2a_drake.systems.steering import Steering, SteeringSystemParams

    from h2a_drake.robots.kinds import motion_limits

    task = get_task(scenario.task)
    # What perception must find: the movable objects, and any fixed one a skeleton phase acts on (a mug tree).
    task_objects = {name.split(".")[0] for ph in task.skeleton for name in ph.objects}
    kind = scenario.robot.kind
    # The robot's facts the systems need (the Panda: their defaults, so its diagram is unchanged).
    robot = {} if kind == "panda" else {"robot": kind, "X_WBase": scenario.robot.X_WBase.GetDeterministicValue()}
    builder = DiagramBuilder()
    builder.AddSystem(station)
    cams = list(station.info.camera_names)
    perception = builder.AddNamedSystem("perception", PointCloudPerception(PointCloudPerceptionParams(
        camera_names=cams, objects=[(o.name, o.model) for o in scenario.objects
                                    if not o.fixed or o.name in task_objects], **robot,
        **({} if kind == "panda" else {"finger_width": scenario.robot.hand_open_width}))))
    for cam in cams:
        for signal in (ports.DEPTH_IMAGE, ports.RGB_IMAGE, ports.CAMERA_POSE, ports.CAMERA_INFO):
            name = f"{cam}.{signal}"
            if perception.HasInputPort(name):
                builder.Connect(station.GetOutputPort(name), perception.GetInputPort(name))
    builder.Connect(station.GetOutputPort(ports.ARM_STATE_ESTIMATED), perception.GetInputPort(ports.ARM_STATE_ESTIMATED))

    sampler = builder.AddNamedSystem("prior_sampler", PriorSampler(phases, priors, seed=config.seed))
    builder.Connect(perception.GetOutputPort("object_clouds"), sampler.GetInputPort("object_clouds"))
    builder.Connect(perception.GetOutputPort("object_poses"), sampler.GetInputPort("object_poses"))

    compose_params = ComposeParams(method=config.method, steering=SteeringParams(
        num_particles=config.num_particles, beta=config.beta, seed=config.seed))
    steering_params = SteeringSystemParams(compose=compose_params, **robot)
    if kind != "panda":
        steering_params = dc.replace(steering_params, open_width=scenario.robot.hand_open_width)
    steering = builder.AddNamedSystem("steering", Steering(steering_params,
                                                           releases=task.releases(), meshcat=meshcat))
    builder.Connect(sampler.GetOutputPort("prior_set"), steering.GetInputPort("prior_set"))
    builder.Connect(perception.GetOutputPort("scene_cloud"), steering.GetInputPort("scene_cloud"))
    builder.Connect(perception.GetOutputPort("object_clouds"), steering.GetInputPort("object_clouds"))
    builder.Connect(station.GetOutputPort(ports.ARM_STATE_ESTIMATED), steering.GetInputPort(ports.ARM_STATE_ESTIMATED))

    kto_params = KinematicTrajectoryOptimizerParams(trajopt=TrajOptParams(velocity_scale=config.velocity_scale,
                                                                          acceleration_scale=config.acceleration_scale))
    if kind != "panda":
        from pydrake.math import RollPitchYaw

        from h2a_drake.planning.collision_world import CollisionWorldParams

        X = robot["X_WBase"]
        kto_params = dc.replace(kto_params, robot=kind, base_xyz=tuple(X.translation()),
                                base_rpy=tuple(RollPitchYaw(X.rotation()).vector()),
                                world=CollisionWorldParams(finger_width=scenario.robot.hand_open_width))
    kto = builder.AddNamedSystem("trajectory_optimizer", KinematicTrajectoryOptimizer(kto_params))
    builder.Connect(steering.GetOutputPort("planning_scene_cloud"), kto.GetInputPort("scene_cloud"))
    builder.Connect(steering.GetOutputPort("planning_object_clouds"), kto.GetInputPort("object_clouds"))
    builder.Connect(station.GetOutputPort(ports.ARM_STATE_ESTIMATED), kto.GetInputPort(ports.ARM_STATE_ESTIMATED))
    builder.Connect(steering.GetOutputPort("plan_request"), kto.GetInputPort("plan_request"))
    builder.Connect(steering.GetOutputPort("plan_alternatives"), kto.GetInputPort("plan_alternatives"))

    from h2a_drake.systems.in_hand_correction import InHandCorrection, InHandCorrectionParams

    # The looks the task names; a segment with an aperture (the hang's handle) keeps its hole where planned.
    anchors = {name: a.center for name, a in task.apertures(scenario).items() if a is not None}
    corrector = builder.AddNamedSystem("in_hand_correction", InHandCorrection(InHandCorrectionParams(
        enabled=config.in_hand_correction, camera_names=cams,
        objects=[(o.name, o.model) for o in scenario.objects if not o.fixed], planner=kto_params,
        looks=task.in_hand_looks(), second_look=task.second_look(), anchors=anchors,
        **({} if kind == "panda" else {"finger_width": scenario.robot.hand_open_width}))))
    builder.Connect(kto.GetOutputPort("plan"), corrector.GetInputPort("plan"))
    for name in ("plan_request", "plan_alternatives"):
        builder.Connect(steering.GetOutputPort(name), corrector.GetInputPort(name))
    builder.Connect(steering.GetOutputPort("planning_scene_cloud"), corrector.GetInputPort("scene_cloud"))
    builder.Connect(steering.GetOutputPort("planning_object_clouds"), corrector.GetInputPort("object_clouds"))
    builder.Connect(perception.GetOutputPort("perception"), corrector.GetInputPort("perception"))
    for cam in cams if config.in_hand_correction else []:
        for signal in (ports.DEPTH_IMAGE, ports.CAMERA_POSE, ports.CAMERA_INFO):
            builder.Connect(station.GetOutputPort(f"{cam}.{signal}"), corrector.GetInputPort(f"{cam}.{signal}"))
    builder.Connect(station.GetOutputPort(ports.ARM_STATE_ESTIMATED), corrector.GetInputPort(ports.ARM_STATE_ESTIMATED))

    to_exec = builder.AddNamedSystem("plan_to_execution", _PlanToExecution(scenario.robot.hand_open_width))
    builder.Connect(corrector.GetOutputPort("plan"), to_exec.get_input_port())
    exec_params = ExecutorParams(velocity_scale=0.6, acceleration_scale=0.6, jerk_scale=0.2)
    if kind != "panda":
        vmax, amax, jmax = motion_limits(kind)
        exec_params = dc.replace(exec_params, num_joints=station.info.num_arm_positions, max_velocity=tuple(vmax),
                                 max_acceleration=tuple(amax), max_jerk=tuple(jmax))
    executor = builder.AddNamedSystem("executor", Executor(exec_params,
                                                           hand_open_width=scenario.robot.hand_open_width))
    builder.Connect(to_exec.get_output_port(), executor.GetInputPort("plan"))
    builder.Connect(station.GetOutputPort(ports.ARM_STATE_ESTIMATED), executor.GetInputPort(ports.ARM_STATE_ESTIMATED))
    builder.Connect(executor.GetOutputPort(ports.ARM_POSITION), station.GetInputPort(ports.ARM_POSITION))
    builder.Connect(executor.GetOutputPort(ports.HAND_COMMAND), station.GetInputPort(ports.HAND_COMMAND))

    systems = {"station": station, "perception": perception, "prior_sampler": sampler, "steering": steering,
               "trajectory_optimizer": kto, "in_hand_correction": corrector, "executor": executor}
    if mcap_log is not None:
        from h2a_drake.systems.mcap_logger import McapLogger

        if kind == "panda":
            logger = builder.AddNamedSystem("mcap_logger", McapLogger(mcap_log))
        else:
            from h2a_drake.robots.tiago import JOINT_NAMES

            logger = builder.AddNamedSystem("mcap_logger", McapLogger(mcap_log, joint_names=JOINT_NAMES))
        builder.Connect(station.GetOutputPort(ports.ARM_STATE_ESTIMATED), logger.GetInputPort(ports.ARM_STATE_ESTIMATED))
        builder.Connect(executor.GetOutputPort(ports.ARM_POSITION), logger.GetInputPort(ports.ARM_POSITION))
        builder.Connect(executor.GetOutputPort(ports.HAND_COMMAND), logger.GetInputPort(ports.HAND_COMMAND))
        builder.Connect(station.GetOutputPort(ports.HAND_STATE), logger.GetInputPort(ports.HAND_STATE))
        builder.Connect(perception.GetOutputPort("scene_cloud"), logger.GetInputPort("scene_cloud"))
        builder.Connect(steering.GetOutputPort("composition"), logger.GetInputPort("composition"))
        systems["mcap_logger"] = logger
    diagram = builder.Build()
    diagram.set_name("h2a_app")
    return diagram, systems


class _PlanToExecution(LeafSystem):
    """PlanResult (trajectory optimiser) -> ExecutionPlan (executor); an unsuccessful plan executes nothing."""

    def __init__(self, hand_open_width: float):
        super().__init__()
        from h2a_drake.execution.plan import ExecutionPlan
        from h2a_drake.planning.phases import PlanResult

        self._open = hand_open_width
        plan = self.DeclareAbstractInputPort("plan", AbstractValue.Make(PlanResult(False, "", [])))
        # Computed when the plan changes, not at every step of the executor that reads it: with the default
        # prerequisites (every source, time included) a PrepareTable plan was rebuilt a thousand times per
        # simulated second.
        self.DeclareAbstractOutputPort("execution_plan", lambda: AbstractValue.Make(ExecutionPlan([])), self._Calc,
                                       prerequisites_of_calc={plan.ticket()})

    def _Calc(self, context, output):
        from h2a_drake.execution.plan import ExecutionPlan, plan_from_phases

        result = self.get_input_port().Eval(context)
        output.set_value(plan_from_phases(result, self._open) if result.success else ExecutionPlan([]))


@dc.dataclass
class RunResult:
    task: str
    variant: str
    seed: int
    method: str
    success: bool
    failure_reason: dict | None
    planning_wall_time_s: float
    num_assemblies: int
    sim_time_s: float
    composition: dict
    details: dict

    def to_json(self) -> dict:
        d = dc.asdict(self)
        d["composition"] = {k: v for k, v in self.composition.items() if k != "steps"}
        return d


#: How often (simulated s) a scene still moving is judged again, see :attr:`AppConfig.rest_timeout_s`.
REST_POLL_S = 0.5
#: How often (simulated s) the execution's HoldMonitor samples which objects touch the robot.
MONITOR_PERIOD_S = 0.1


def advance_until_judged(simulator, judge, t_end: float, rest_timeout_s: float, poll_s: float = REST_POLL_S,
                         monitor=None, monitor_period_s: float = MONITOR_PERIOD_S):
    """Advances ``simulator`` to ``t_end`` and returns ``judge()`` (an :class:`~h2a_drake.tasks.base.Outcome`).
    While the verdict is ``still_moving`` it advances ``poll_s`` more and judges again, up to ``rest_timeout_s``
    past ``t_end``: a mug released onto a branch swings for a few seconds before it hangs still, and is judged
    once it has come to rest (or is still moving at the timeout). Every other verdict is final at once.
    ``monitor`` (a callable of the simulated time) is called every ``monitor_period_s`` on the way."""
    advance_to(simulator, t_end, monitor, monitor_period_s)
    outcome = judge()
    t, t_last = t_end, t_end + max(rest_timeout_s, 0.0)
    while not outcome.success and outcome.reason.startswith("still_moving") and t < t_last - 1e-9:
        t = min(t + poll_s, t_last)
        advance_to(simulator, t, monitor, monitor_period_s)
        outcome = judge()
    return outcome


def advance_to(simulator, t_to: float, monitor=None, monitor_period_s: float = MONITOR_PERIOD_S):
    """``simulator.AdvanceTo(t_to)``, calling ``monitor(t)`` every ``monitor_period_s`` on the way (if given)."""
    if monitor is None:
        simulator.AdvanceTo(t_to)
        return
    t = simulator.get_context().get_time()
    while t < t_to - 1e-9:
        t = min(t + monitor_period_s, t_to)
        simulator.AdvanceTo(t)
        monitor(t)


def execute_with_corrections(simulator, corrector, hand_open_width: float, monitor=None) -> float:
    """Advances ``simulator`` through every in-hand observation of the plan (forcing ``corrector``'s event
    in each hold, :class:`~h2a_drake.systems.in_hand_correction.InHandCorrection`) and returns the duration of
    the plan as it stands after them (from the plan's start, t = 0)."""
    from h2a_drake.execution.plan import plan_from_phases

    root = simulator.get_mutable_context()
    context = corrector.GetMyMutableContextFromRoot(root)
    while True:
        times = corrector.observation_times(context, hand_open_width)
        if not times:
            break
        advance_to(simulator, times[0], monitor)
        corrector.ExecuteForcedEvents(corrector.GetMyMutableContextFromRoot(root))
        context = corrector.GetMyMutableContextFromRoot(root)
    plan = corrector.GetOutputPort("plan").Eval(context)
    return plan_from_phases(plan, hand_open_width).duration


def run_trial(scenario: Scenario, seed: int, config: AppConfig, *, meshcat=None, mcap_path: Path | None = None,
              phases=None, priors=None) -> RunResult:
    """Builds station and app for (scenario, seed), plans, executes in simulation, judges."""
    from h2a_drake.station import MakeStation

    config = config_for_robot(config, scenario)
    if phases is None or priors is None:
        phases, priors = load_priors(config, scenario)
    config = dc.replace(config, seed=seed)
    station = MakeStation(scenario, seed, meshcat=meshcat)
    log = None
    if mcap_path is not None:
        from h2a_drake.logs.mcap_log import McapRunLog

        log = McapRunLog(mcap_path, metadata={"task": scenario.task, "variant": scenario.variant, "seed": seed,
                                              "method": config.method})
    try:
        diagram, systems = MakeAppDiagram(station, scenario, config, phases, priors, meshcat=meshcat, mcap_log=log)
        simulator = Simulator(diagram)
        root = simulator.get_mutable_context()
        simulator.Initialize()
        t0 = time.perf_counter()
        for name in ("perception", "prior_sampler", "steering", "trajectory_optimizer"):
            system = systems[name]
            try:
                system.ExecuteForcedEvents(system.GetMyMutableContextFromRoot(root))
            except RuntimeError as e:
                return _failed(scenario, seed, config, {"stage": name, "reason": str(e).splitlines()[0]},
                               time.perf_counter() - t0, 0, {})
        planning_time = time.perf_counter() - t0
        steering_out = systems["steering"].GetOutputPort("composition").Eval(
            systems["steering"].GetMyContextFromRoot(root))
        kto = systems["trajectory_optimizer"]
        plan = kto.GetOutputPort("plan").Eval(kto.GetMyContextFromRoot(root))
        n_assemblies = int(steering_out.get("num_assemblies", 0))
        # Which composition the optimiser planned (0: steering's choice; k: its k-th alternative, after the
        # ones before it were refused, with their reasons).
        steering_out = {**steering_out, "planned_candidate": int(plan.candidate), "refused_plans": list(plan.refused)}
        if not plan.success:
            reason = {"stage": "trajectory_optimizer", "phase": plan.failed_phase,
                      "constraint": plan.failed_constraint, "reason": plan.reason,
                      "composition_feasible": steering_out.get("feasible"),
                      "alternatives_refused": len(plan.refused)}
            return _failed(scenario, seed, config, reason, planning_time, n_assemblies, steering_out)
        if meshcat is not None:
            from h2a_drake.views import animate_particles, publish_plan

            steering = systems["steering"]
            publish_plan(meshcat, np.concatenate([steering._kin.tcp_pose(p.q)[:, :3, 3] for p in plan.phases]))
            meshcat.StartRecording()
            animate_particles(meshcat, steering.particle_paths)
        plant = station.GetSubsystemByName("plant")
        task = get_task(scenario.task)
        from h2a_drake.execution.monitor import HoldMonitor
        from h2a_drake.tasks.base import PhaseType

        # The objects the plan grasps: where the robot last touched each tells where a lost one was lost.
        held = HoldMonitor(plant, [ph.objects[0].split(".")[0] for ph in task.skeleton
                                   if ph.type == PhaseType.AGENT_OBJECT and ph.objects])
        executor = systems["executor"]
        plant_context, executor_context = plant.GetMyContextFromRoot(root), executor.GetMyContextFromRoot(root)

        def monitor(t):
            held.sample(plant_context, t, executor.GetOutputPort("status").Eval(executor_context).phase)

        # Through the in-hand observations (the plan may be re-aimed there), then to the end, and judged.
        corrector = systems["in_hand_correction"]
        duration = execute_with_corrections(simulator, corrector, scenario.robot.hand_open_width, monitor)
        steering_out["in_hand_corrections"] = corrector.GetOutputPort("corrections").Eval(
            corrector.GetMyContextFromRoot(root))
        outcome = advance_until_judged(
            simulator, lambda: task.check_success(plant, plant_context, scenario),
            duration + config.settle_time_s, config.rest_timeout_s, monitor=monitor)
        if meshcat is not None:
            meshcat.StopRecording()
            meshcat.PublishRecording()
        if log is not None:
            log.json("/trial/outcome", root.get_time(), outcome.to_json())
        failure = execution_failure(outcome, steering_out["in_hand_corrections"], held.describe())
        details = {**outcome.details, "held": held.summary()}
        return RunResult(scenario.task, scenario.variant, seed, config.method, outcome.success, failure,
                         planning_time, n_assemblies, float(root.get_time()), steering_out, details)
    except BaseException:
        if log is not None:
            log.abort()
            log = None
        raise
    finally:
        if log is not None:
            log.close()


def execution_failure(outcome, corrections: list, last_touched: str | None) -> dict | None:
    """The failure reason of an executed trial (None: it succeeded). Where an in-hand look found the tool out of
    the hand (the plan stopped there), that is the reason (``tool_lost: ...``) and the verdict on the scene is
    kept beside it (``outcome``); ``last_touched`` says where the robot last touched each grasped object."""
    if outcome.success:
        return None
    lost = next((c for c in corrections if c.get("lost")), None)
    failure = {"stage": "execution", "reason": f"tool_lost: {lost['reason']}" if lost else outcome.reason}
    if lost:
        failure["outcome"] = outcome.reason
    if last_touched:
        failure["last_touched"] = last_touched
    return failure


def _failed(scenario, seed, config, reason, planning_time, n_assemblies, composition) -> RunResult:
    return RunResult(scenario.task, scenario.variant, seed, config.method, False, reason, planning_time,
                     n_assemblies, 0.0, composition, {})
