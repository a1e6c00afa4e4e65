"""MakeStation: every scenario builds; its ports equal the written contract; randomisation is seeded and bounded."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from h2a_drake import ports
from h2a_drake.config import load_scenario
from h2a_drake.station import MakeStation
from h2a_drake.tasks import get_task
from tests.conftest import all_scenarios


@pytest.mark.parametrize("file,name", all_scenarios(), ids=lambda x: getattr(x, "name", x))
def test_every_scenario_builds_with_the_port_contract(file, name):
    scenario = load_scenario(file, name)
    station = MakeStation(scenario, seed=0)
    expected = ports.expected_ports(station.info.camera_names, sim=True)
    assert ports.port_map(station) == expected
    assert len(station.info.camera_names) >= 2
    context = station.CreateDefaultContext()
    n = station.info.num_arm_positions  # the robot's chain: the Panda 7, TIAGo 11
    assert n == len(scenario.robot.q0)
    assert station.GetOutputPort(ports.ARM_STATE_ESTIMATED).Eval(context).shape == (2 * n,)
    np.testing.assert_allclose(station.GetOutputPort(ports.ARM_STATE_ESTIMATED).Eval(context)[:n], scenario.robot.q0)
    np.testing.assert_allclose(station.GetOutputPort(ports.HAND_STATE).Eval(context), [scenario.robot.hand_open_width, 0])


def test_randomisation_is_reproducible_and_bounded(pour_s1):
    task = get_task(pour_s1.task)
    a = task.sample_object_poses(pour_s1, seed=7)
    b = task.sample_object_poses(pour_s1, seed=7)
    c = task.sample_object_poses(pour_s1, seed=8)
    for name in a:
        np.testing.assert_array_equal(a[name].GetAsMatrix4(), b[name].GetAsMatrix4())
    assert any(not np.allclose(a[n].translation(), c[n].translation()) for n in a)
    for seed in range(30):
        poses = task.sample_object_poses(pour_s1, seed)
        for placement in pour_s1.objects:
            X = poses[placement.name]
            d = X.translation()[:2] - [placement.x, placement.y]
            assert np.all(np.abs(d) <= placement.randomize_xy_m + 1e-12)
            yaw = np.arctan2(X.rotation().matrix()[1, 0], X.rotation().matrix()[0, 0])
            dyaw = (yaw - np.deg2rad(placement.yaw_deg) + np.pi) % (2 * np.pi) - np.pi
            assert abs(dyaw) <= np.deg2rad(placement.randomize_yaw_deg) + 1e-9
    nominal = task.sample_object_poses(pour_s1, seed=None)
    np.testing.assert_allclose(nominal["bowl"].translation()[:2], [pour_s1.object("bowl").x, pour_s1.object("bowl").y])


def test_station_seed_sets_initial_object_poses(pour_s1):
    station = MakeStation(pour_s1, seed=3)
    plant = station.GetSubsystemByName("plant")
    context = plant.CreateDefaultContext()
    expected = get_task(pour_s1.task).sample_object_poses(pour_s1, 3)
    for name, X in expected.items():
        body = plant.GetBodyByName("body", plant.GetModelInstanceByName(name))
        np.testing.assert_allclose(body.EvalPoseInWorld(context).GetAsMatrix4(), X.GetAsMatrix4(), atol=1e-12)


def test_arm_follows_position_command_and_hand_width(pour_s1):
    station = MakeStation(pour_s1, seed=0)
    builder = DiagramBuilder()
    builder.AddSystem(station)
    q_cmd = np.asarray(pour_s1.robot.q0) + np.array([0.2, 0.1, 0.0, 0.1, 0.0, -0.1, 0.2])
    arm = builder.AddSystem(ConstantVectorSource(q_cmd))
    hand = builder.AddSystem(ConstantVectorSource([0.03]))
    builder.Connect(arm.get_output_port(), station.GetInputPort(ports.ARM_POSITION))
    builder.Connect(hand.get_output_port(), station.GetInputPort(ports.HAND_COMMAND))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(1.0)
    ctx = station.GetMyContextFromRoot(simulator.get_context())
    q = station.GetOutputPort(ports.ARM_STATE_ESTIMATED).Eval(ctx)[:7]
    np.testing.assert_allclose(q, q_cmd, atol=5e-3)
    assert abs(station.GetOutputPort(ports.HAND_STATE).Eval(ctx)[0] - 0.03) < 2e-3


def test_cameras_render_rgbd_with_pose_and_intrinsics(pour_s1):
    station = MakeStation(pour_s1, seed=0)
    context = station.CreateDefaultContext()
    name = station.info.camera_names[0]
    rgb = station.GetOutputPort(f"{name}.rgb_image").Eval(context)
    depth = station.GetOutputPort(f"{name}.depth_image").Eval(context)
    info = station.GetOutputPort(f"{name}.intrinsics").Eval(context)
    X_WC = station.GetOutputPort(f"{name}.X_WC").Eval(context)
    assert (rgb.width(), rgb.height()) == (640, 480) == (info.width(), info.height())
    d = np.asarray(depth.data)[..., 0]
    finite = np.isfinite(d) & (d > 0)
    assert finite.mean() > 0.5  # the table fills most of the view
    # The pixel at the image centre looks along the camera's +z: its depth lands on the scene near the target.
    v, u = 240, 320
    p_C = np.array([(u - info.center_x()) / info.focal_x(), (v - info.center_y()) / info.focal_y(), 1.0]) * d[v, u]
    p_W = X_WC.multiply(p_C)
    assert abs(p_W[2]) < 0.2 and np.linalg.norm(p_W[:2] - np.asarray(pour_s1.cameras[0].target[:2])) < 0.25
    assert len(np.unique(np.asarray(rgb.data)[..., :3].reshape(-1, 3), axis=0)) > 20
