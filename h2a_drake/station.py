"""``MakeStation``: the simulated robot cell, exporting the port contract of :mod:`h2a_drake.ports`.

The station is a Drake Diagram: a discrete (SAP) MultibodyPlant with the table, the robot (``robot.kind``:
the Panda arm and hand on the table, or TIAGo, base on the floor, with the wide gripper),
the task objects and the task's extra bodies; a SceneGraph with a VTK renderer; RGB-D cameras; the arm's
joint position controller and the hand's width controller. The robot's controllers are the plant's own
PD-controlled actuators (implicit in SAP, hence stable at stiff gains); the arm and hand bodies are
gravity-compensated, as the Franka's own controller does. Cameras render only when their ports are read.

Per-trial randomisation is baked into the plant's default state, so ``station.CreateDefaultContext()`` is
the trial's initial state for ``MakeStation(scenario, seed)``.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineVtk,
    Meshcat,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    RenderCameraCore,
    RenderEngineVtkParams,
    Role,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import (
    ConstantValueSource,
    MatrixGain,
    StateInterpolatorWithDiscreteDerivative,
)
from pydrake.common.value import AbstractValue
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from h2a_drake import ports
from h2a_drake.config import CameraSpec, Scenario
from h2a_drake.paths import MODELS_DIR, PACKAGE_NAME
from h2a_drake.tasks import get_task
from h2a_drake.tasks.base import TABLE_TOP_Z

RENDERER_NAME = "vtk"


@dc.dataclass
class StationInfo:
    """Facts about a built station that planners and tests need (the sim's ground truth stays in the plant)."""

    scenario: Scenario
    seed: int | None
    X_WO: dict  # initial object poses (name -> RigidTransform)
    camera_names: list[str]
    #: The robot kind and the length of ``arm.position`` (its chain: the Panda 7, TIAGo 11).
    robot_kind: str = "panda"
    num_arm_positions: int = 7


def MakeStation(scenario: Scenario, seed: int | None = None, *, meshcat: Meshcat | None = None,
                time_step: float | None = None, lcm=None) -> Diagram:
    """Builds the station for ``scenario``: simulated, with the trial's randomisation drawn from ``seed``.

    Returns a Diagram named ``station`` whose ports are exactly :data:`h2a_drake.ports.STATION_PORTS` plus
    ``camera{i}.*`` per camera and the ``sim.`` ground-truth ports. ``station.info`` is a
    :class:`StationInfo`; the plant is ``station.GetSubsystemByName("plant")``.

    When ``scenario.backend`` is ``!Hardware`` it builds the hardware station instead
    (:func:`h2a_drake.hardware.station.MakeHardwareStation`: the same ports less the ``sim.`` ones, over
    LCM, on ``lcm`` or the backend's ``lcm_url``); ``seed``, ``meshcat`` and ``time_step`` concern only the
    simulation and are then unused.
    """
    from h2a_drake.config import Hardware

    if isinstance(scenario.backend, Hardware):
        from h2a_drake.hardware.station import MakeHardwareStation

        return MakeHardwareStation(scenario, lcm=lcm)

    from h2a_drake.assets.objects import object_sdf_url, prepare_objects
    from h2a_drake.robots.panda import add_panda, apply_srdf_collision_filters

    task = get_task(scenario.task)
    builder = DiagramBuilder()
    plant_config = scenario.plant_config
    if time_step is not None:
        plant_config = dc.replace(plant_config, time_step=time_step)
    plant, scene_graph = AddMultibodyPlant(plant_config, builder)
    plant.set_name("plant")
    scene_graph.set_name("scene_graph")
    scene_graph.AddRenderer(RENDERER_NAME, MakeRenderEngineVtk(RenderEngineVtkParams()))

    _add_table(plant, scenario)

    # Robot.
    X_WBase = scenario.robot.X_WBase.GetDeterministicValue()
    tiago = None
    if scenario.robot.kind == "tiago":
        from h2a_drake.robots.tiago import add_tiago

        tiago = add_tiago(plant, scene_graph, X_WBase, with_hand=True)
        panda = None
    else:
        panda = add_panda(plant, X_WBase, with_hand=True)

    # Objects.
    prepare_objects()
    parser = Parser(plant)
    parser.package_map().Add(PACKAGE_NAME, str(MODELS_DIR))
    X_WO = task.sample_object_poses(scenario, seed)
    for placement in scenario.objects:
        (instance,) = parser.AddModels(url=object_sdf_url(placement.model))
        plant.RenameModelInstance(instance, placement.name)
        body = plant.GetBodyByName("body", instance)
        if placement.fixed:
            plant.WeldFrames(plant.world_frame(), body.body_frame(), X_WO[placement.name])
    task.add_extra_models(plant, scenario)

    # Robot controllers: PD-controlled actuators, gravity compensated bodies.
    robot = scenario.robot
    if tiago is not None:
        return _finish_tiago(builder, plant, scene_graph, scenario, seed, task, X_WO, tiago, meshcat)
    for joint_name in panda.arm_joint_names:
        _actuator_of(plant, joint_name, panda.arm).set_controller_gains(
            PdControllerGains(p=robot.arm_kp, d=robot.arm_kd))
    for joint_name in panda.finger_joint_names:
        _actuator_of(plant, joint_name, panda.hand).set_controller_gains(
            PdControllerGains(p=robot.hand_kp, d=robot.hand_kd))
    plant.set_gravity_enabled(panda.arm, False)
    plant.set_gravity_enabled(panda.hand, False)

    plant.Finalize()
    apply_srdf_collision_filters(plant, scene_graph, panda)
    _exclude_mount_collisions(plant, scene_graph, panda)

    # Default (initial) state of the trial.
    _set_default_object_poses(plant, scenario, task, X_WO, seed)
    q0 = np.asarray(robot.q0, dtype=float)
    plant.SetDefaultPositions(panda.arm, q0)
    half = 0.5 * robot.hand_open_width
    plant.SetDefaultPositions(panda.hand, [half, half])

    dt = plant.time_step()
    # Arm: position command -> desired state (q, v) of the PD actuators.
    arm_interp = builder.AddNamedSystem(
        "arm_command_interpolator", StateInterpolatorWithDiscreteDerivative(7, dt, suppress_initial_transient=True))
    builder.Connect(arm_interp.get_output_port(), plant.get_desired_state_input_port(panda.arm))
    builder.ExportInput(arm_interp.get_input_port(), ports.ARM_POSITION)
    builder.ExportOutput(plant.get_state_output_port(panda.arm), ports.ARM_STATE_ESTIMATED)
    _add_hand_ports(builder, plant, panda.hand, dt)

    camera_names = _add_cameras_and_ground_truth(builder, plant, scene_graph, scenario, meshcat)

    diagram = builder.Build()
    diagram.set_name("station")
    diagram.info = StationInfo(scenario=scenario, seed=seed, X_WO=X_WO, camera_names=camera_names)
    diagram.panda = panda
    diagram.robot = panda
    return diagram


def _finish_tiago(builder, plant, scene_graph, scenario, seed, task, X_WO, tiago, meshcat) -> Diagram:
    """The rest of MakeStation for TIAGo: gains, default state, the chain's ports, cameras, ground truth.

    ``arm.position`` (11) is the chain base x, y, yaw, torso, arm_1..7 (:data:`h2a_drake.robots.tiago.JOINT_NAMES`);
    one interpolator gives its desired state, split over the base, torso and arm instances' PD inputs, and
    ``arm.state_estimated`` is [q (11); v (11)] gathered from their state outputs. The robot rides on its
    holonomic joints: its gravity is off and its bodies do not collide with the floor.
    """
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet
    from pydrake.systems.primitives import Multiplexer

    from h2a_drake.robots.tiago import set_tiago_pd_gains

    robot = scenario.robot
    set_tiago_pd_gains(plant, tiago, hand_gains=(robot.hand_kp, robot.hand_kd))
    for instance in tiago.instances:
        plant.set_gravity_enabled(instance, False)
    plant.Finalize()
    inspector = scene_graph.model_inspector()
    floor = [g for g in plant.GetCollisionGeometriesForBody(plant.world_body()) if inspector.GetName(g).endswith("floor")]
    robot_geoms = GeometrySet()
    for instance in tiago.instances:
        for b in plant.GetBodyIndices(instance):
            robot_geoms.Add(plant.GetCollisionGeometriesForBody(plant.get_body(b)))
    scene_graph.collision_filter_manager().Apply(
        CollisionFilterDeclaration().ExcludeBetween(GeometrySet(floor), robot_geoms))

    _set_default_object_poses(plant, scenario, task, X_WO, seed)
    q0 = np.asarray(robot.q0, dtype=float)
    plant.SetDefaultPositions(tiago.base, q0[:3])
    plant.SetDefaultPositions(tiago.torso, q0[3:4])
    plant.SetDefaultPositions(tiago.arm, q0[4:])
    half = 0.5 * robot.hand_open_width
    plant.SetDefaultPositions(tiago.hand, [half, half])

    n, dt = len(q0), plant.time_step()
    arm_interp = builder.AddNamedSystem(
        "arm_command_interpolator", StateInterpolatorWithDiscreteDerivative(n, dt, suppress_initial_transient=True))
    builder.ExportInput(arm_interp.get_input_port(), ports.ARM_POSITION)
    parts = ((tiago.base, range(0, 3)), (tiago.torso, range(3, 4)), (tiago.arm, range(4, n)))
    mux = builder.AddNamedSystem("arm_state_mux", Multiplexer([2 * len(r) for _, r in parts]))
    offset = 0
    gather = np.zeros((2 * n, 2 * n))  # [qb vb qt vt qa va] -> [q; v]
    for k, (instance, rows) in enumerate(parts):
        rows = np.array(list(rows))
        pick = np.zeros((2 * len(rows), 2 * n))
        pick[np.arange(len(rows)), rows] = 1.0
        pick[len(rows) + np.arange(len(rows)), n + rows] = 1.0
        split = builder.AddNamedSystem(f"arm_desired_state_{k}", MatrixGain(pick))
        builder.Connect(arm_interp.get_output_port(), split.get_input_port())
        builder.Connect(split.get_output_port(), plant.get_desired_state_input_port(instance))
        builder.Connect(plant.get_state_output_port(instance), mux.get_input_port(k))
        gather[rows, offset + np.arange(len(rows))] = 1.0
        gather[n + rows, offset + len(rows) + np.arange(len(rows))] = 1.0
        offset += 2 * len(rows)
    to_chain = builder.AddNamedSystem("arm_state_to_chain", MatrixGain(gather))
    builder.Connect(mux.get_output_port(0), to_chain.get_input_port())
    builder.ExportOutput(to_chain.get_output_port(), ports.ARM_STATE_ESTIMATED)
    _add_hand_ports(builder, plant, tiago.hand, dt)

    camera_names = _add_cameras_and_ground_truth(builder, plant, scene_graph, scenario, meshcat)
    diagram = builder.Build()
    diagram.set_name("station")
    diagram.info = StationInfo(scenario=scenario, seed=seed, X_WO=X_WO, camera_names=camera_names,
                               robot_kind="tiago", num_arm_positions=n)
    diagram.tiago = tiago
    diagram.robot = tiago
    return diagram


def _set_default_object_poses(plant: MultibodyPlant, scenario: Scenario, task, X_WO: dict, seed) -> None:
    """The trial's initial state of the objects: free bodies at their sampled poses, then the task's extras."""
    for placement in scenario.objects:
        if not placement.fixed:
            body = plant.GetBodyByName("body", plant.GetModelInstanceByName(placement.name))
            plant.SetDefaultFloatingBaseBodyPose(body, X_WO[placement.name])
    task.set_extra_default_poses(plant, scenario, X_WO, seed)


def _add_hand_ports(builder: DiagramBuilder, plant: MultibodyPlant, hand, dt: float) -> None:
    """``hand.command`` (width) -> symmetric finger targets (each finger opens by half the width), and the
    fingers' state -> ``hand.state`` (width, rate)."""
    width_to_fingers = builder.AddNamedSystem("hand_width_to_fingers", MatrixGain(np.array([[0.5], [0.5]])))
    hand_interp = builder.AddNamedSystem(
        "hand_command_interpolator", StateInterpolatorWithDiscreteDerivative(2, dt, suppress_initial_transient=True))
    builder.Connect(width_to_fingers.get_output_port(), hand_interp.get_input_port())
    builder.Connect(hand_interp.get_output_port(), plant.get_desired_state_input_port(hand))
    builder.ExportInput(width_to_fingers.get_input_port(), ports.HAND_COMMAND)
    fingers_to_width = builder.AddNamedSystem(
        "hand_state_to_width", MatrixGain(np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]])))
    builder.Connect(plant.get_state_output_port(hand), fingers_to_width.get_input_port())
    builder.ExportOutput(fingers_to_width.get_output_port(), ports.HAND_STATE)


def _add_cameras_and_ground_truth(builder: DiagramBuilder, plant: MultibodyPlant, scene_graph, scenario: Scenario,
                                  meshcat) -> list[str]:
    """The scenario's RGB-D cameras, the ``sim.*`` ground-truth outputs (for tests, privileged solvers and
    success checks only) and the Meshcat view; returns the camera names."""
    camera_names = []
    for spec in scenario.cameras:
        _add_camera(builder, plant, scene_graph, spec)
        camera_names.append(spec.name)

    builder.ExportOutput(plant.get_body_poses_output_port(), ports.SIM_BODY_POSES)
    builder.ExportOutput(plant.get_state_output_port(), ports.SIM_PLANT_STATE)
    builder.ExportOutput(plant.get_contact_results_output_port(), ports.SIM_CONTACT_RESULTS)
    builder.ExportOutput(scene_graph.get_query_output_port(), ports.SIM_QUERY_OBJECT)

    if meshcat is not None:
        MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                       MeshcatVisualizerParams(role=Role.kIllustration, prefix="station"))
    return camera_names


def _actuator_of(plant: MultibodyPlant, joint_name: str, instance):
    """The actuator of a joint (before Finalize, where GetJointActuatorIndices is not yet available)."""
    from pydrake.multibody.tree import JointActuatorIndex

    joint = plant.GetJointByName(joint_name, instance)
    for i in range(plant.num_actuators()):
        actuator = plant.get_joint_actuator(JointActuatorIndex(i))
        if actuator.joint().index() == joint.index():
            return actuator
    raise RuntimeError(f"joint {joint_name} has no actuator")


def _exclude_mount_collisions(plant: MultibodyPlant, scene_graph, panda) -> None:
    """The arm is bolted to the table: its base links' coarse collision spheres may not touch the table."""
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    world = GeometrySet(plant.GetCollisionGeometriesForBody(plant.world_body()))
    base = GeometrySet()
    for name in ("panda_link0", "panda_link1"):
        base.Add(plant.GetCollisionGeometriesForBody(plant.GetBodyByName(name, panda.arm)))
    scene_graph.collision_filter_manager().Apply(CollisionFilterDeclaration().ExcludeBetween(world, base))


def _add_table(plant: MultibodyPlant, scenario: Scenario) -> None:
    from pydrake.geometry import Box, ProximityProperties, AddContactMaterial
    from pydrake.multibody.plant import CoulombFriction

    sx, sy, sz = scenario.table_size
    cx, cy = scenario.table_center_xy
    X_WT = RigidTransform([cx, cy, TABLE_TOP_Z - sz / 2])
    props = ProximityProperties()
    AddContactMaterial(friction=CoulombFriction(0.5, 0.5), properties=props)
    plant.RegisterCollisionGeometry(plant.world_body(), X_WT, Box(sx, sy, sz), "table", props)
    plant.RegisterVisualGeometry(plant.world_body(), X_WT, Box(sx, sy, sz), "table", [0.72, 0.6, 0.45, 1.0])
    # A floor far below, so that dropped objects come to rest somewhere checkable.
    floor_z = TABLE_TOP_Z - 0.75
    X_WF = RigidTransform([0.0, 0.0, floor_z - 0.05])
    plant.RegisterCollisionGeometry(plant.world_body(), X_WF, Box(6.0, 6.0, 0.1), "floor", props)


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> RigidTransform:
    """X_WC of a camera at ``eye`` looking at ``target`` (C: +z forward, +x right, +y down)."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return RigidTransform(RotationMatrix(np.column_stack([x, y, z])), eye)


def camera_info(spec: CameraSpec) -> CameraInfo:
    return CameraInfo(width=spec.width, height=spec.height, focal_x=spec.fx, focal_y=spec.fy,
                      center_x=(spec.width - 1) / 2.0, center_y=(spec.height - 1) / 2.0)


def _add_camera(builder: DiagramBuilder, plant: MultibodyPlant, scene_graph, spec: CameraSpec) -> None:
    info = camera_info(spec)
    core = RenderCameraCore(RENDERER_NAME, info, ClippingRange(0.01, 10.0), RigidTransform())
    color = ColorRenderCamera(core, False)
    depth = DepthRenderCamera(core, DepthRange(spec.depth_near, spec.depth_far))
    X_WC = look_at(spec.eye, spec.target)
    world_id = plant.GetBodyFrameIdOrThrow(plant.world_body().index())
    sensor = builder.AddNamedSystem(f"{spec.name}_sensor", RgbdSensor(world_id, X_WC, color, depth))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    builder.ExportOutput(sensor.color_image_output_port(), f"{spec.name}.{ports.RGB_IMAGE}")
    builder.ExportOutput(sensor.depth_image_32F_output_port(), f"{spec.name}.{ports.DEPTH_IMAGE}")
    builder.ExportOutput(sensor.label_image_output_port(), f"sim.{spec.name}.{ports.LABEL_IMAGE}")
    pose_source = builder.AddNamedSystem(f"{spec.name}_pose", ConstantValueSource(AbstractValue.Make(X_WC)))
    builder.ExportOutput(pose_source.get_output_port(), f"{spec.name}.{ports.CAMERA_POSE}")
    info_source = builder.AddNamedSystem(f"{spec.name}_info", ConstantValueSource(AbstractValue.Make(info)))
    builder.ExportOutput(info_source.get_output_port(), f"{spec.name}.{ports.CAMERA_INFO}")
