"""The station's port contract: the one place the names are written down.

Every station backend (the Drake simulation of :mod:`h2a_drake.station`, and the hardware station that
speaks the robot's LCM messages) exports exactly these ports, named ``{model}.{signal}``. Ports whose names
start with ``sim.`` exist only in simulation (ground truth); the application's systems never read them,
except where a config explicitly asks for privileged perception.

| port | direction | value |
|---|---|---|
| ``arm.position`` | input | (n,) commanded positions of the robot's chain (rad; m for prismatic joints) |
| ``arm.state_estimated`` | output | (2n,) measured chain positions then velocities |
| ``hand.command`` | input | (1,) commanded finger width (distance between the fingers), m, 0 … 0.08 (TIAGo's wide gripper 0 … 0.14); a value below 0 (down to −0.04) closes onto whatever is held with a grip force that grows with the gap (the width controller is a PD on the finger positions; −0.03 gives ~25–35 N per finger) |
| ``hand.state`` | output | (2,) measured finger width, m, and its rate, m/s |
| ``camera{i}.rgb_image`` | output | ImageRgba8U, 640×480 by default |
| ``camera{i}.depth_image`` | output | ImageDepth32F, metres along the optical axis (0/inf where none) |
| ``camera{i}.X_WC`` | output | RigidTransform, the camera's pose in the world (C: +z forward, +x right, +y down) |
| ``camera{i}.intrinsics`` | output | CameraInfo (width, height, fx, fy, cx, cy) |
| ``sim.body_poses`` | output | the plant's body poses (ground truth) |
| ``sim.plant_state`` | output | the plant's full state vector |
| ``sim.contact_results`` | output | ContactResults |
| ``sim.query_object`` | output | SceneGraph QueryObject |
| ``sim.camera{i}.label_image`` | output | ImageLabel16I, the render label of each pixel |

**The robot's chain** (a design decision, so that every application system is robot-agnostic and the Executor
streams one vector): ``arm.position`` / ``arm.state_estimated`` carry the robot's whole actuated body chain, in
the order of its :class:`~h2a_drake.planning.kinematics.BatchedKinematics`, whatever of it is an "arm". The
Panda: n = 7 (panda_joint1..7). TIAGo: n = 11 (base x, y (m, about the scenario's ``X_WBase``), base yaw,
torso lift (m), arm_1..7; :data:`h2a_drake.robots.tiago.JOINT_NAMES`), the station splitting the command over
its base, torso and arm. A built station says n as ``station.info.num_arm_positions`` (and its kind as
``station.info.robot_kind``); :func:`h2a_drake.robots.kinds.robot_dof` gives it from the scenario's
``robot.kind``. ``hand.*`` is the same for every robot: one width in, width and rate out.
"""

ARM_POSITION = "arm.position"
ARM_STATE_ESTIMATED = "arm.state_estimated"
HAND_COMMAND = "hand.command"
HAND_STATE = "hand.state"

RGB_IMAGE = "rgb_image"
DEPTH_IMAGE = "depth_image"
LABEL_IMAGE = "label_image"
CAMERA_POSE = "X_WC"
CAMERA_INFO = "intrinsics"

SIM_BODY_POSES = "sim.body_poses"
SIM_PLANT_STATE = "sim.plant_state"
SIM_CONTACT_RESULTS = "sim.contact_results"
SIM_QUERY_OBJECT = "sim.query_object"

ROBOT_INPUTS = (ARM_POSITION, HAND_COMMAND)
ROBOT_OUTPUTS = (ARM_STATE_ESTIMATED, HAND_STATE)
CAMERA_SIGNALS = (RGB_IMAGE, DEPTH_IMAGE, CAMERA_POSE, CAMERA_INFO)
SIM_OUTPUTS = (SIM_BODY_POSES, SIM_PLANT_STATE, SIM_CONTACT_RESULTS, SIM_QUERY_OBJECT)


def expected_ports(camera_names: list[str], *, sim: bool) -> tuple[set[str], set[str]]:
    """(input port names, output port names) a station with these cameras must export."""
    inputs = set(ROBOT_INPUTS)
    outputs = set(ROBOT_OUTPUTS)
    for name in camera_names:
        outputs |= {f"{name}.{signal}" for signal in CAMERA_SIGNALS}
        if sim:
            outputs.add(f"sim.{name}.{LABEL_IMAGE}")
    if sim:
        outputs |= set(SIM_OUTPUTS)
    return inputs, outputs


def port_map(system) -> tuple[set[str], set[str]]:
    """The (input, output) port names a built station actually exports."""
    inputs = {system.get_input_port(i).get_name() for i in range(system.num_input_ports())}
    outputs = {system.get_output_port(i).get_name() for i in range(system.num_output_ports())}
    return inputs, outputs
