"""``MakeHardwareStation``: the real cell through LCM, exporting exactly the sim station's non-``sim.`` ports.

What ``MakeStation`` builds when the scenario's ``backend`` is ``!Hardware`` (:class:`h2a_drake.config.Hardware`):

| port | from / to |
|---|---|
| ``arm.position`` (in) | :class:`~h2a_drake.hardware.safety.StatusWatchdog` → :class:`~h2a_drake.hardware.safety.CommandLimiter` → ``lcmt_panda_command`` (:class:`~h2a_drake.hardware.messages.PandaPositionCommandPublisher`) on ``arm_command_channel`` |
| ``arm.state_estimated`` (out) | ``lcmt_panda_status`` on ``arm_status_channel`` → ``PandaStatusReceiver`` (measured positions, velocities) |
| ``hand.command`` (in) | :class:`~h2a_drake.hardware.safety.HandHold` → :class:`~h2a_drake.hardware.messages.HandCommandToWsg` → ``SchunkWsgCommandSender`` → ``lcmt_schunk_wsg_command`` on ``hand_command_channel`` |
| ``hand.state`` (out) | ``lcmt_schunk_wsg_status`` on ``hand_status_channel`` → ``SchunkWsgStatusReceiver`` |
| ``camera{i}.rgb_image``, ``.depth_image`` (out) | ``lcmt_image_array`` → ``LcmImageArrayToImages``, or :class:`~h2a_drake.hardware.realsense.RealSenseRgbd` |
| ``camera{i}.X_WC``, ``.intrinsics`` (out) | the calibration in the scenario file |

Initialisation (``Simulator.Initialize``) waits up to ``status_wait_s`` for the first arm and hand status
and ``camera_wait_s`` for each camera's first images, and fails with one clear line when they do not come;
so the application's first look at the robot (the Executor's, perception's) is a measured one, and the
first command sent is the measured position. The safety systems are subsystems ``arm_watchdog`` and
``arm_limiter`` (their ``status`` ports report faults and limit activity; see ``station.hardware``).
"""

from __future__ import annotations

import dataclasses as dc
import numpy as np

from h2a_drake import ports
from h2a_drake.config import Hardware, HardwareCamera, Scenario
from h2a_drake.errors import H2AError

CAMERA_SOURCES = ("lcm", "realsense")


def camera_channel(camera: HardwareCamera) -> str:
    """The ``lcmt_image_array`` channel of a camera (``DRAKE_RGBD_CAMERA_IMAGES_{name}`` unless set)."""
    return camera.channel or f"DRAKE_RGBD_CAMERA_IMAGES_{camera.name}"


def hardware_backend(scenario: Scenario, where: str = "") -> Hardware:
    """The scenario's :class:`Hardware` backend, validated; one clear line on anything wrong."""
    hw = scenario.backend
    where = where or f"scenario {scenario.task}/{scenario.variant}"
    if not isinstance(hw, Hardware):
        raise H2AError(f"{where} has no Hardware backend (add `backend: !Hardware {{...}}`, see "
                       f"diagrams/hardware_franka.scenarios.yaml)")
    positive = ("command_period_s", "status_wait_s", "status_timeout_s", "max_tracking_error_rad",
                "velocity_limit_scale", "sim_status_period_s")
    for name in positive:
        value = getattr(hw, name)
        if not (np.isfinite(value) and value > 0):
            raise H2AError(f"{where}: backend.{name} must be a positive number, got {value}")
    for name in ("camera_wait_s", "joint_limit_margin_rad", "sim_camera_period_s", "hand_move_force_n",
                 "hand_squeeze_force_n_per_m", "hand_max_force_n"):
        value = getattr(hw, name)
        if not (np.isfinite(value) and value >= 0):
            raise H2AError(f"{where}: backend.{name} must be a number >= 0, got {value}")
    if hw.velocity_limit_scale > 1.0:
        raise H2AError(f"{where}: backend.velocity_limit_scale must be in (0, 1], got {hw.velocity_limit_scale}")
    lo, hi = np.asarray(hw.workspace_min, float), np.asarray(hw.workspace_max, float)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(np.isfinite(lo)) or not np.all(np.isfinite(hi)) \
            or np.any(lo >= hi):
        raise H2AError(f"{where}: backend.workspace_min/max must be 3 finite numbers each, min < max "
                       f"(got {hw.workspace_min} and {hw.workspace_max})")
    for name in ("arm_command_channel", "arm_status_channel", "hand_command_channel", "hand_status_channel"):
        if not getattr(hw, name):
            raise H2AError(f"{where}: backend.{name} must not be empty")
    sim_names = [c.name for c in scenario.cameras]
    if sim_names and sorted(c.name for c in hw.cameras) != sorted(sim_names):
        raise H2AError(f"{where}: backend.cameras must calibrate the scenario's cameras ({', '.join(sim_names)}), "
                       f"got {', '.join(c.name for c in hw.cameras) or 'none'}")
    seen = set()
    for cam in hw.cameras:
        if not cam.name or cam.name in seen:
            raise H2AError(f"{where}: every backend camera needs a unique name (got {cam.name!r} twice or empty)")
        seen.add(cam.name)
        if cam.source not in CAMERA_SOURCES:
            raise H2AError(f"{where}: camera {cam.name!r} has unknown source {cam.source!r} "
                           f"(known: {', '.join(CAMERA_SOURCES)})")
        if cam.width <= 0 or cam.height <= 0 or not (cam.fx > 0 and cam.fy > 0) \
                or not np.all(np.isfinite([cam.fx, cam.fy, cam.cx, cam.cy])):
            raise H2AError(f"{where}: camera {cam.name!r} has invalid intrinsics")
    return hw


@dc.dataclass
class HardwareHandles:
    """What a built hardware station holds besides its ports (``station.hardware``)."""

    lcm: object
    backend: Hardware
    watchdog: object  # StatusWatchdog
    limiter: object  # CommandLimiter

    def watchdog_status(self, root_context):
        """The watchdog's :class:`~h2a_drake.hardware.safety.WatchdogStatus` in a context of the root diagram."""
        return self.watchdog.GetOutputPort("status").Eval(self.watchdog.GetMyContextFromRoot(root_context))

    def limiter_status(self, root_context):
        """The limiter's :class:`~h2a_drake.hardware.safety.LimiterStatus` in a context of the root diagram."""
        return self.limiter.GetOutputPort("status").Eval(self.limiter.GetMyContextFromRoot(root_context))


def MakeHardwareStation(scenario: Scenario, *, lcm=None, backend: Hardware | None = None):
    """Builds the hardware station for ``scenario`` (its ``backend`` must be ``!Hardware``).

    ``lcm``: the ``DrakeLcm`` to use (default: one opened on ``backend.lcm_url``); ``backend`` overrides the
    scenario's (e.g. with other waits). Returns a Diagram named ``station`` with ``station.info`` (a
    :class:`h2a_drake.station.StationInfo` without object poses: the world is not known in advance) and
    ``station.hardware`` (:class:`HardwareHandles`).
    """
    from drake import lcmt_panda_status, lcmt_schunk_wsg_command, lcmt_schunk_wsg_status
    from pydrake.manipulation import PandaStatusReceiver, SchunkWsgCommandSender, SchunkWsgStatusReceiver
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
    from pydrake.systems.primitives import Multiplexer

    from h2a_drake.hardware.lcm_bus import make_lcm
    from h2a_drake.hardware.messages import HandCommandToWsg, HandForceParams, PandaPositionCommandPublisher
    from h2a_drake.hardware.safety import ArmLimits, CommandLimiter, HandHold, StatusWatchdog
    from h2a_drake.station import StationInfo

    if backend is not None:
        scenario = dc.replace(scenario, backend=backend)
    hw = hardware_backend(scenario)
    if lcm is None:
        lcm = make_lcm(hw.lcm_url)
    period = hw.command_period_s
    b = DiagramBuilder()
    b.AddNamedSystem("lcm_interface", LcmInterfaceSystem(lcm))

    # Arm status -> arm.state_estimated.
    status_sub = b.AddNamedSystem("arm_status_subscriber", LcmSubscriberSystem.Make(
        hw.arm_status_channel, lcmt_panda_status, lcm, use_cpp_serializer=True,
        wait_for_message_on_initialization_timeout=hw.status_wait_s))
    status_rx = b.AddNamedSystem("arm_status_receiver", PandaStatusReceiver(7))
    b.Connect(status_sub.get_output_port(), status_rx.get_input_port())
    mux = b.AddNamedSystem("arm_state_mux", Multiplexer([7, 7]))
    b.Connect(status_rx.get_position_measured_output_port(), mux.get_input_port(0))
    b.Connect(status_rx.get_velocity_measured_output_port(), mux.get_input_port(1))
    b.ExportOutput(mux.get_output_port(), ports.ARM_STATE_ESTIMATED)

    # arm.position -> watchdog -> limits -> lcmt_panda_command. The safety systems read the status decoded in
    # Python (a second subscription to the same channel: the C++ message is opaque to Python).
    status_py = b.AddNamedSystem("arm_status_subscriber_py", LcmSubscriberSystem.Make(
        hw.arm_status_channel, lcmt_panda_status, lcm, use_cpp_serializer=False,
        wait_for_message_on_initialization_timeout=hw.status_wait_s))
    watchdog = b.AddNamedSystem("arm_watchdog", StatusWatchdog(period, hw.status_timeout_s,
                                                               hw.max_tracking_error_rad))
    limiter = b.AddNamedSystem("arm_limiter", CommandLimiter(ArmLimits.from_scenario(scenario, hw), period))
    publisher = b.AddNamedSystem("arm_command_publisher",
                                 PandaPositionCommandPublisher(lcm, hw.arm_command_channel, period))
    b.Connect(status_py.get_output_port(), watchdog.GetInputPort("panda_status"))
    b.Connect(status_py.get_output_port(), limiter.GetInputPort("panda_status"))
    b.Connect(watchdog.GetOutputPort("position"), limiter.GetInputPort("position"))
    b.Connect(limiter.GetOutputPort("position"), publisher.GetInputPort("position"))
    b.Connect(limiter.GetOutputPort("ready"), publisher.GetInputPort("ready"))
    b.ExportInput(watchdog.GetInputPort("position"), ports.ARM_POSITION)

    # Hand: frozen while the arm watchdog holds, then mapped onto the WSG command.
    hand_hold = b.AddNamedSystem("hand_hold", HandHold(period, scenario.robot.hand_open_width))
    b.Connect(watchdog.GetOutputPort("fault"), hand_hold.GetInputPort("fault"))
    to_wsg = b.AddNamedSystem("hand_command_to_wsg", HandCommandToWsg(HandForceParams(
        hw.hand_move_force_n, hw.hand_squeeze_force_n_per_m, hw.hand_max_force_n)))
    b.Connect(hand_hold.GetOutputPort(ports.HAND_COMMAND), to_wsg.GetInputPort(ports.HAND_COMMAND))
    wsg_tx = b.AddNamedSystem("hand_command_sender", SchunkWsgCommandSender(hw.hand_move_force_n))
    b.Connect(to_wsg.GetOutputPort("position"), wsg_tx.get_position_input_port())
    b.Connect(to_wsg.GetOutputPort("force_limit"), wsg_tx.get_force_limit_input_port())
    hand_pub = b.AddNamedSystem("hand_command_publisher", LcmPublisherSystem.Make(
        hw.hand_command_channel, lcmt_schunk_wsg_command, lcm, publish_period=period, use_cpp_serializer=True))
    b.Connect(wsg_tx.get_command_output_port(), hand_pub.get_input_port())
    b.ExportInput(hand_hold.GetInputPort(ports.HAND_COMMAND), ports.HAND_COMMAND)
    hand_sub = b.AddNamedSystem("hand_status_subscriber", LcmSubscriberSystem.Make(
        hw.hand_status_channel, lcmt_schunk_wsg_status, lcm, use_cpp_serializer=True,
        wait_for_message_on_initialization_timeout=hw.status_wait_s))
    wsg_rx = b.AddNamedSystem("hand_status_receiver", SchunkWsgStatusReceiver())
    b.Connect(hand_sub.get_output_port(), wsg_rx.get_status_input_port())
    b.ExportOutput(wsg_rx.get_state_output_port(), ports.HAND_STATE)

    # Cameras.
    for cam in hw.cameras:
        _add_camera(b, cam, lcm, hw.camera_wait_s)

    diagram = b.Build()
    diagram.set_name("station")
    diagram.info = StationInfo(scenario=scenario, seed=None, X_WO={}, camera_names=[c.name for c in hw.cameras])
    diagram.hardware = HardwareHandles(lcm=lcm, backend=hw, watchdog=watchdog, limiter=limiter)
    return diagram


def camera_info(cam: HardwareCamera):
    from pydrake.systems.sensors import CameraInfo

    return CameraInfo(width=cam.width, height=cam.height, focal_x=cam.fx, focal_y=cam.fy,
                      center_x=cam.cx, center_y=cam.cy)


def _add_camera(b, cam: HardwareCamera, lcm, wait_s: float) -> None:
    from drake import lcmt_image_array
    from pydrake.common.value import AbstractValue
    from pydrake.systems.lcm import LcmSubscriberSystem
    from pydrake.systems.primitives import ConstantValueSource
    from pydrake.systems.sensors import LcmImageArrayToImages

    if cam.source == "lcm":
        sub = b.AddNamedSystem(f"{cam.name}_subscriber", LcmSubscriberSystem.Make(
            camera_channel(cam), lcmt_image_array, lcm, use_cpp_serializer=True,
            wait_for_message_on_initialization_timeout=wait_s))
        images = b.AddNamedSystem(f"{cam.name}_images", LcmImageArrayToImages())
        b.Connect(sub.get_output_port(), images.image_array_t_input_port())
        rgb, depth = images.color_image_output_port(), images.depth_image_output_port()
    else:
        from h2a_drake.hardware.realsense import RealSenseRgbd

        sensor = b.AddNamedSystem(f"{cam.name}_realsense", RealSenseRgbd(cam))
        rgb, depth = sensor.GetOutputPort("rgb_image"), sensor.GetOutputPort("depth_image")
    b.ExportOutput(rgb, f"{cam.name}.{ports.RGB_IMAGE}")
    b.ExportOutput(depth, f"{cam.name}.{ports.DEPTH_IMAGE}")
    X_WC = cam.X_WC.GetDeterministicValue()
    pose = b.AddNamedSystem(f"{cam.name}_pose", ConstantValueSource(AbstractValue.Make(X_WC)))
    b.ExportOutput(pose.get_output_port(), f"{cam.name}.{ports.CAMERA_POSE}")
    info = b.AddNamedSystem(f"{cam.name}_info", ConstantValueSource(AbstractValue.Make(camera_info(cam))))
    b.ExportOutput(info.get_output_port(), f"{cam.name}.{ports.CAMERA_INFO}")


def initialize_or_explain(simulator, station) -> None:
    """``simulator.Initialize()``, turning the subscribers' wait timeouts into one clear line."""
    try:
        simulator.Initialize()
    except RuntimeError as e:
        text = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        if "Timed out" in text:
            hw = station.hardware.backend
            raise H2AError(f"no answer from the robot: {text} (is drake-franka-driver / the hand driver / the "
                           f"camera publisher running on {hw.lcm_url}? waits: status {hw.status_wait_s} s, "
                           f"cameras {hw.camera_wait_s} s)") from e
        raise

