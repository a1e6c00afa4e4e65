"""Scenario schemas: plain dataclasses loaded from ``diagrams/*.scenarios.yaml`` by pydrake's typed YAML.

A scenarios file holds one top-level key per variant (``S1``, ``S2``, ``OOD``) and may share parts through
YAML anchors and merge keys. Every command that takes a scenario takes ``FILE --name NAME [--seed S]``;
:func:`load_scenario` is the one place that reads such a file.

Poses in the files are :class:`pydrake.common.schema.Transform` (translation in metres, rotation as
``!Rpy {deg: [r, p, y]}``), all expressed in the world frame W, whose origin is the robot base on the table
top (+z up, +x away from the robot).
"""

# No `from __future__ import annotations` here: pydrake.common.yaml reads the real type objects.
import dataclasses as dc
import typing
from pathlib import Path

import numpy as np
from pydrake.common.schema import Transform
from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed
from pydrake.multibody.plant import MultibodyPlantConfig

from h2a_drake.errors import H2AError


@dc.dataclass
class ObjectPlacement:
    """One task object on the table.

    ``model`` names an object of the project's catalogue (:mod:`h2a_drake.assets.objects`); ``name`` is
    its model-instance name in the plant and the role the task refers to it by (``tool``/``target`` are
    resolved through the task's skeleton). ``x, y, yaw_deg`` place the object's bottom centre on the table.
    Per-trial randomisation adds a uniform offset of up to ``±randomize_xy_m`` and ``±randomize_yaw_deg``.
    """

    name: str = ""
    model: str = ""
    x: float = 0.5
    y: float = 0.0
    yaw_deg: float = 0.0
    fixed: bool = False
    randomize_xy_m: float = 0.1
    randomize_yaw_deg: float = 30.0


@dc.dataclass
class RobotConfig:
    """The robot and its hand.

    ``kind``: ``panda`` (default; ``X_WBase`` is panda_link0 on the table, ``q0`` its 7 joints) or ``tiago``
    (``X_WBase`` is tiago_base_origin, the floor point under its moving base, z = −0.75 m; ``q0`` its 11
    chain coordinates base x, y (m, about X_WBase), yaw, torso lift (m), arm_1..7; its PD gains are
    :data:`h2a_drake.robots.tiago.PD_GAINS`, so ``arm_kp``/``arm_kd`` are unused; the hand is the wide
    gripper, ``hand_open_width`` up to 0.14 m). See :mod:`h2a_drake.robots.kinds`.
    """

    kind: str = "panda"
    X_WBase: Transform = dc.field(default_factory=Transform)
    q0: list[float] = dc.field(default_factory=lambda: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    # Joint-space PD gains of the position-controlled arm (the robot's own controller, implicit in SAP).
    arm_kp: float = 3000.0
    arm_kd: float = 150.0
    # Hand: width command (m) -> symmetric finger targets; gains per finger.
    hand_kp: float = 1500.0
    hand_kd: float = 40.0
    hand_open_width: float = 0.08


@dc.dataclass
class CameraSpec:
    """An RGB-D camera fixed in the world, aimed from ``eye`` at ``target`` (RealSense-D435-like defaults).

    The camera frame C follows Drake's convention: +z along the optical axis, +x right, +y down.
    """

    name: str = "camera0"
    eye: list[float] = dc.field(default_factory=lambda: [1.1, 0.6, 0.6])
    target: list[float] = dc.field(default_factory=lambda: [0.5, 0.0, 0.05])
    width: int = 640
    height: int = 480
    fx: float = 615.0
    fy: float = 615.0
    depth_near: float = 0.1
    depth_far: float = 3.0


@dc.dataclass
class TaskParams:
    """Task-specific knobs. Fields a task does not use are ignored by it."""

    # PourInBowl: number of spheres in the container, their radius and mass, success fraction.
    num_particles: int = 20
    particle_radius: float = 0.007
    particle_mass: float = 0.003
    success_fraction: float = 0.8
    # HangMugTree / PrepareTable: how long the scene must stay put after release (s).
    settle_time_s: float = 2.0
    # Trimming threshold for the object-object segment of demonstrations (m), used by the video stage.
    trim_threshold_m: float = 0.18
    # ... and its end: the last still window of at least this long (s) ends the interaction, cutting a
    # retreat after a held final pose (pouring: hold tilted, then un-tilt and withdraw). 0: the last frame.
    trim_end_still_s: float = 0.0


@dc.dataclass
class Sim:
    """Station backend: the Drake simulation of :mod:`h2a_drake.station` (the default, ``backend: !Sim {}``)."""


@dc.dataclass
class HardwareCamera:
    """One calibrated RGB-D camera of the real cell (a hardware station's ``camera{i}.*`` ports).

    ``source`` is ``lcm`` (``lcmt_image_array`` messages on ``channel``, one colour and one depth image,
    depth in metres as 32-bit floats: what the sim robot publishes) or ``realsense`` (a RealSense read
    through pyrealsense2 in this process; ``serial`` picks one when several are connected). The calibration
    is ``X_WC`` (the colour optical frame C in the world W: +z forward, +x right, +y down) and the pinhole
    intrinsics of the colour image, to which the depth image is aligned.
    """

    name: str = "camera0"
    source: str = "lcm"
    channel: str = ""  # "" means DRAKE_RGBD_CAMERA_IMAGES_{name}
    serial: str = ""
    X_WC: Transform = dc.field(default_factory=Transform)
    width: int = 640
    height: int = 480
    fx: float = 615.0
    fy: float = 615.0
    cx: float = 319.5
    cy: float = 239.5


@dc.dataclass
class Hardware:
    """Station backend: the real cell through LCM (``backend: !Hardware {...}``), see :mod:`h2a_drake.hardware`.

    The arm speaks drake-franka-driver's ``lcmt_panda_command`` / ``lcmt_panda_status`` (position mode), the
    hand that driver's Panda-hand ``lcmt_schunk_wsg_command`` / ``lcmt_schunk_wsg_status``, the cameras
    ``lcmt_image_array`` (or pyrealsense2). Safety limits apply on the controller side before any command
    is sent. The ``sim_*`` fields configure only the sim robot (``h2a sim-robot``) that stands in for it.
    """

    lcm_url: str = "udpm://239.255.76.67:7667?ttl=0"
    arm_command_channel: str = "PANDA_COMMAND"
    arm_status_channel: str = "PANDA_STATUS"
    hand_command_channel: str = "PANDA_HAND_COMMAND"
    hand_status_channel: str = "PANDA_HAND_STATUS"
    # Controller side: command period; waits for the first status / images at initialisation (s; a camera
    # wait of 0 does not wait); the watchdog's status age and tracking-error bounds.
    command_period_s: float = 0.002
    status_wait_s: float = 5.0
    camera_wait_s: float = 5.0
    status_timeout_s: float = 0.05
    max_tracking_error_rad: float = 0.1
    # Limits enforced before a command is sent: joint position limits (the URDF's, less a margin), joint
    # velocity limits (the URDF's, i.e. Franka's published ones, times a scale), the TCP inside a box in W.
    joint_limit_margin_rad: float = 0.02
    velocity_limit_scale: float = 1.0
    workspace_min: list[float] = dc.field(default_factory=lambda: [0.15, -0.6, 0.01])
    workspace_max: list[float] = dc.field(default_factory=lambda: [0.85, 0.6, 0.9])
    # Hand: the grasp force (N) sent with a width >= 0, and with a squeeze (width < 0): per metre below 0,
    # capped (the Franka hand's continuous force is 70 N).
    hand_move_force_n: float = 40.0
    hand_squeeze_force_n_per_m: float = 2000.0
    hand_max_force_n: float = 70.0
    cameras: list[HardwareCamera] = dc.field(default_factory=list)
    # Sim robot only: its status and image publishing periods (drake-franka-driver publishes at 1 kHz).
    sim_status_period_s: float = 0.002
    sim_camera_period_s: float = 0.1


@dc.dataclass
class Scenario:
    """Everything that defines one task variant; one trial adds a seed."""

    task: str = ""
    variant: str = ""
    description: str = ""
    objects: list[ObjectPlacement] = dc.field(default_factory=list)
    robot: RobotConfig = dc.field(default_factory=RobotConfig)
    task_params: TaskParams = dc.field(default_factory=TaskParams)
    # Drake's default SAP near-rigid threshold (1.0) regularises stiff contacts with light bodies. Under it
    # the pads' friction on a held mug crept: the mug turned 33° about the closing axis over a 4 s carry,
    # against gravity (HangMugTree S2 seed 105, session 9; 18° at 1 ms, so a time-step artefact); at 0.1 it
    # turned 3°, with gravity. The hang and PrepareTable scenarios set 0.1 in their files. PourInBowl keeps
    # 1.0, under which the grasps of the shipped grasp prior were verified: at 0.1 its S2 and OOD trials
    # poured in 6 of 12 (seeds 100-105), and OOD seed 105's grasp pushed the cup away instead of lifting it.
    plant_config: MultibodyPlantConfig = dc.field(
        default_factory=lambda: MultibodyPlantConfig(
            time_step=0.002,
            discrete_contact_approximation="sap",
            contact_model="hydroelastic_with_fallback",
            sap_near_rigid_threshold=1.0,
        )
    )
    cameras: list[CameraSpec] = dc.field(default_factory=list)
    table_size: list[float] = dc.field(default_factory=lambda: [1.4, 1.4, 0.05])
    table_center_xy: list[float] = dc.field(default_factory=lambda: [0.45, 0.0])
    # Which station MakeStation builds: the simulation (default) or the real cell through LCM.
    backend: typing.Union[Sim, Hardware] = dc.field(default_factory=Sim)

    def object(self, name: str) -> ObjectPlacement:
        for placement in self.objects:
            if placement.name == name:
                return placement
        raise H2AError(
            f"scenario {self.task}/{self.variant} has no object named {name!r} "
            f"(it has: {', '.join(o.name for o in self.objects) or 'none'})"
        )


def load_scenario(filename: "str | Path", name: str) -> "Scenario":
    """Loads top-level scenario ``name`` of a scenarios YAML file, with one clear error on bad input."""
    path = Path(filename)
    if not path.is_file():
        raise H2AError(f"scenario file not found: {path}")
    names = scenario_names(path)
    if name not in names:
        raise H2AError(f"unknown scenario name {name!r} in {path} (it has: {', '.join(names)})")
    try:
        scenario = yaml_load_typed(schema=Scenario, filename=str(path), child_name=name, defaults=Scenario())
    except Exception as e:  # pydrake raises RuntimeError with a multi-line message
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise H2AError(f"cannot read scenario {name!r} from {path}: {first}") from e
    if not scenario.variant:
        scenario.variant = name
    _validate(scenario, path, name)
    return scenario


def scenario_names(filename: str | Path) -> list[str]:
    """The top-level scenario names of a file (keys not starting with an underscore or a dot)."""
    import yaml

    class _TagTolerantLoader(yaml.SafeLoader):
        """Reads pydrake's tags (``!Rpy``, ``!Hardware``, ...) as the plain nodes they tag."""

    def _untagged(loader, _suffix, node):
        if isinstance(node, yaml.MappingNode):
            return loader.construct_mapping(node)
        return loader.construct_sequence(node) if isinstance(node, yaml.SequenceNode) else loader.construct_scalar(node)

    _TagTolerantLoader.add_multi_constructor("!", _untagged)
    path = Path(filename)
    try:
        data = yaml.load(path.read_text(), Loader=_TagTolerantLoader)
    except yaml.YAMLError as e:
        raise H2AError(f"{path} is not valid YAML: {str(e).splitlines()[0]}") from e
    except FileNotFoundError:
        raise H2AError(f"scenario file not found: {path}") from None
    if not isinstance(data, dict):
        raise H2AError(f"{path} holds no scenarios (expected a mapping of names to scenarios)")
    return [k for k in data if isinstance(k, str) and not k.startswith(("_", "."))]


def dump_scenario(scenario: Scenario) -> str:
    return yaml_dump_typed(scenario)


def _validate(scenario: Scenario, path: Path, name: str) -> None:
    from h2a_drake.tasks import task_names

    where = f"{path}:{name}"
    if scenario.task not in task_names():
        raise H2AError(f"{where}: unknown task {scenario.task!r} (known: {', '.join(task_names())})")
    seen = set()
    for o in scenario.objects:
        if not o.name or not o.model:
            raise H2AError(f"{where}: every object needs a name and a model")
        if o.name in seen:
            raise H2AError(f"{where}: object name {o.name!r} appears twice")
        seen.add(o.name)
        if not np.all(np.isfinite([o.x, o.y, o.yaw_deg, o.randomize_xy_m, o.randomize_yaw_deg])):
            raise H2AError(f"{where}: object {o.name!r} has a non-finite placement")
    from h2a_drake.robots.kinds import ROBOT_KINDS, robot_dof

    if scenario.robot.kind not in ROBOT_KINDS:
        raise H2AError(f"{where}: unknown robot.kind {scenario.robot.kind!r} (known: {', '.join(ROBOT_KINDS)})")
    dof = robot_dof(scenario.robot.kind)
    if len(scenario.robot.q0) != dof:
        raise H2AError(f"{where}: robot.q0 needs {dof} joint values for a {scenario.robot.kind}, "
                       f"got {len(scenario.robot.q0)}")


def require_sim_backend(scenario: "Scenario", command: str, instead: str) -> None:
    """One clear line when a command that simulates is given a ``!Hardware`` scenario."""
    if isinstance(scenario.backend, Hardware):
        raise H2AError(f"{command}: scenario {scenario.task}/{scenario.variant} has a !Hardware backend; "
                       f"this command simulates (use {instead})")
