"""``MakeSimRobot``: the simulation station wrapped so that it speaks only the robot's LCM messages.

Drake's ``examples/hardware_sim`` is the precedent. The station of :func:`h2a_drake.station.MakeStation`
(the same scenario with the ``Sim`` backend, the same seed) sits behind

* ``lcmt_panda_command`` → ``PandaCommandReceiver`` (position mode; before the first command it holds the
  measured position it latched at initialisation) → ``arm.position``;
* ``arm.state_estimated`` and the received command → ``PandaStatusSender`` → ``lcmt_panda_status`` every
  ``sim_status_period_s`` (``joint_position_desired`` is the command being tracked, as libfranka's ``q_d``);
* ``lcmt_schunk_wsg_command`` → ``SchunkWsgCommandReceiver`` (the signed target width; see
  :mod:`h2a_drake.hardware.messages`) → ``hand.command``, and ``hand.state`` → ``SchunkWsgStatusSender``;
* each ``lcm``-source camera of the backend that the simulation also has: colour and depth →
  ``ImageToLcmImageArrayT`` → ``lcmt_image_array`` every ``sim_camera_period_s`` (0: no images).

The ``sim.`` ports stay inside: ``robot.station`` is the simulation station (its plant judges success).
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np

from h2a_drake import ports
from h2a_drake.config import Scenario, Sim


@dc.dataclass
class SimRobotInfo:
    station: object  # the simulation station (Diagram)
    lcm: object
    published_cameras: list[str]


def MakeSimRobot(scenario: Scenario, seed: int | None = None, *, lcm=None, meshcat=None,
                 camera_period_s: float | None = None):
    """The sim robot for a scenario with a ``!Hardware`` backend (whose channels it serves).

    ``lcm`` defaults to one opened on the backend's ``lcm_url``; ``camera_period_s`` overrides
    ``sim_camera_period_s`` (0 publishes no images). Returns a Diagram named ``sim_robot`` with no ports;
    ``robot.info`` is a :class:`SimRobotInfo`.
    """
    from drake import lcmt_image_array, lcmt_panda_command, lcmt_panda_status, lcmt_schunk_wsg_command, \
        lcmt_schunk_wsg_status
    from pydrake.manipulation import (
        PandaCommandReceiver,
        PandaControlMode,
        PandaStatusSender,
        SchunkWsgCommandReceiver,
        SchunkWsgStatusSender,
    )
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
    from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer
    from pydrake.systems.sensors import ImageToLcmImageArrayT, PixelType

    from h2a_drake.hardware.lcm_bus import make_lcm
    from h2a_drake.hardware.station import camera_channel, hardware_backend
    from h2a_drake.station import MakeStation

    hw = hardware_backend(scenario)
    if lcm is None:
        lcm = make_lcm(hw.lcm_url)
    period = hw.sim_camera_period_s if camera_period_s is None else float(camera_period_s)
    station = MakeStation(dc.replace(scenario, backend=Sim()), seed, meshcat=meshcat)
    b = DiagramBuilder()
    b.AddSystem(station)
    b.AddNamedSystem("lcm_interface", LcmInterfaceSystem(lcm))

    # Arm.
    demux = b.AddNamedSystem("arm_state_demux", Demultiplexer([7, 7]))
    b.Connect(station.GetOutputPort(ports.ARM_STATE_ESTIMATED), demux.get_input_port())
    cmd_sub = b.AddNamedSystem("arm_command_subscriber", LcmSubscriberSystem.Make(
        hw.arm_command_channel, lcmt_panda_command, lcm, use_cpp_serializer=True))
    cmd_rx = b.AddNamedSystem("arm_command_receiver", PandaCommandReceiver(7, PandaControlMode.kPosition))
    b.Connect(cmd_sub.get_output_port(), cmd_rx.get_message_input_port())
    b.Connect(demux.get_output_port(0), cmd_rx.get_position_measured_input_port())
    b.Connect(cmd_rx.get_commanded_position_output_port(), station.GetInputPort(ports.ARM_POSITION))
    status_tx = b.AddNamedSystem("arm_status_sender", PandaStatusSender(7))
    zeros = b.AddNamedSystem("zeros", ConstantVectorSource(np.zeros(7)))
    b.Connect(demux.get_output_port(0), status_tx.get_position_measured_input_port())
    b.Connect(demux.get_output_port(1), status_tx.get_velocity_measured_input_port())
    b.Connect(cmd_rx.get_commanded_position_output_port(), status_tx.get_position_commanded_input_port())
    for port in (status_tx.get_velocity_commanded_input_port(), status_tx.get_acceleration_commanded_input_port(),
                 status_tx.get_torque_commanded_input_port(), status_tx.get_torque_measured_input_port(),
                 status_tx.get_torque_external_input_port()):
        b.Connect(zeros.get_output_port(), port)
    status_pub = b.AddNamedSystem("arm_status_publisher", LcmPublisherSystem.Make(
        hw.arm_status_channel, lcmt_panda_status, lcm, publish_period=hw.sim_status_period_s,
        use_cpp_serializer=True))
    b.Connect(status_tx.get_output_port(), status_pub.get_input_port())

    # Hand.
    hand_sub = b.AddNamedSystem("hand_command_subscriber", LcmSubscriberSystem.Make(
        hw.hand_command_channel, lcmt_schunk_wsg_command, lcm, use_cpp_serializer=True))
    hand_rx = b.AddNamedSystem("hand_command_receiver", SchunkWsgCommandReceiver(
        initial_position=scenario.robot.hand_open_width, initial_force=hw.hand_move_force_n))
    b.Connect(hand_sub.get_output_port(), hand_rx.GetInputPort("command_message"))
    b.Connect(hand_rx.get_position_output_port(), station.GetInputPort(ports.HAND_COMMAND))
    hand_tx = b.AddNamedSystem("hand_status_sender", SchunkWsgStatusSender())
    b.Connect(station.GetOutputPort(ports.HAND_STATE), hand_tx.get_state_input_port())
    hand_pub = b.AddNamedSystem("hand_status_publisher", LcmPublisherSystem.Make(
        hw.hand_status_channel, lcmt_schunk_wsg_status, lcm, publish_period=hw.sim_status_period_s,
        use_cpp_serializer=True))
    b.Connect(hand_tx.get_output_port(), hand_pub.get_input_port())

    # Cameras.
    published = []
    if period > 0:
        sim_cams = set(station.info.camera_names)
        for cam in hw.cameras:
            if cam.source != "lcm" or cam.name not in sim_cams:
                continue
            # zlib-compressed: in Drake 1.51, LcmImageArrayToImages decodes an *uncompressed* 32-bit depth image
            # wrongly (75% of its pixels differ); compressed ones round-trip exactly (tested).
            to_lcm = b.AddNamedSystem(f"{cam.name}_to_lcm", ImageToLcmImageArrayT(do_compress=True))
            color = to_lcm.DeclareImageInputPort[PixelType.kRgba8U]("color")
            depth = to_lcm.DeclareImageInputPort[PixelType.kDepth32F]("depth")
            b.Connect(station.GetOutputPort(f"{cam.name}.{ports.RGB_IMAGE}"), color)
            b.Connect(station.GetOutputPort(f"{cam.name}.{ports.DEPTH_IMAGE}"), depth)
            pub = b.AddNamedSystem(f"{cam.name}_publisher", LcmPublisherSystem.Make(
                camera_channel(cam), lcmt_image_array, lcm, publish_period=period, use_cpp_serializer=True))
            b.Connect(to_lcm.image_array_t_msg_output_port(), pub.get_input_port())
            published.append(cam.name)

    diagram = b.Build()
    diagram.set_name("sim_robot")
    diagram.info = SimRobotInfo(station=station, lcm=lcm, published_cameras=published)
    return diagram
