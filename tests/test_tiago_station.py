"""TIAGo as the second embodiment: its station (the same port contract over its 11-joint chain), its planning
world and kinematics through the same systems, and the Panda's object–object priors shared unchanged."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from h2a_drake import ports
from h2a_drake.config import load_scenario
from h2a_drake.errors import H2AError
from h2a_drake.paths import DIAGRAMS_DIR
from h2a_drake.robots.tiago import JOINT_NAMES, Q_HOME

TIAGO_FILES = ("tiago_pour_in_bowl.scenarios.yaml", "tiago_hang_mug_tree.scenarios.yaml")


@pytest.fixture(scope="module")
def tiago_s1():
    return load_scenario(DIAGRAMS_DIR / "tiago_pour_in_bowl.scenarios.yaml", "S1")


@pytest.fixture(scope="module")
def tiago_world():
    from h2a_drake.planning.collision_world import CollisionWorldParams, build_collision_world

    return build_collision_world(None, CollisionWorldParams(finger_width=0.14), robot="tiago")


@pytest.mark.parametrize("file", TIAGO_FILES)
def test_tiago_scenarios_share_the_panda_objects_and_put_the_base_on_the_floor(file):
    from h2a_drake.config import scenario_names

    panda_file = DIAGRAMS_DIR / file.removeprefix("tiago_")
    assert scenario_names(DIAGRAMS_DIR / file) == scenario_names(panda_file) == ["S1", "S2", "OOD"]
    for name in ("S1", "S2", "OOD"):
        tiago, panda = load_scenario(DIAGRAMS_DIR / file, name), load_scenario(panda_file, name)
        assert (tiago.robot.kind, panda.robot.kind) == ("tiago", "panda")
        assert tiago.objects == panda.objects and tiago.task == panda.task
        np.testing.assert_allclose(tiago.robot.q0, Q_HOME)
        p = tiago.robot.X_WBase.GetDeterministicValue().translation()
        assert p[2] == pytest.approx(-0.75)  # the floor
        # Out of the arm's reach from where it stands: the base has to move.
        nearest = min(np.hypot(o.x - p[0], o.y - p[1]) for o in tiago.objects)
        assert nearest > 1.2


def test_robot_kind_and_q0_are_checked_with_one_line(tmp_path):
    text = (DIAGRAMS_DIR / "tiago_pour_in_bowl.scenarios.yaml").read_text()
    bad_kind = tmp_path / "a.scenarios.yaml"
    bad_kind.write_text(text.replace("kind: tiago", "kind: spot"))
    with pytest.raises(H2AError, match="unknown robot.kind 'spot'"):
        load_scenario(bad_kind, "S1")
    short = tmp_path / "b.scenarios.yaml"
    short.write_text(text.replace("q0: [0.0, 0.0, 0.0, 0.15, ", "q0: ["))
    with pytest.raises(H2AError, match="needs 11 joint values for a tiago"):
        load_scenario(short, "S1")


def test_tiago_station_exports_the_contract_and_holds_then_tracks_its_chain(tiago_s1):
    from h2a_drake.station import MakeStation

    station = MakeStation(tiago_s1, seed=0)
    assert ports.port_map(station) == ports.expected_ports(station.info.camera_names, sim=True)
    assert (station.info.robot_kind, station.info.num_arm_positions) == ("tiago", 11)
    assert station.GetInputPort(ports.ARM_POSITION).size() == 11
    ctx = station.CreateDefaultContext()
    q0 = np.asarray(tiago_s1.robot.q0)
    station.GetInputPort(ports.ARM_POSITION).FixValue(ctx, q0)
    station.GetInputPort(ports.HAND_COMMAND).FixValue(ctx, [0.10])
    sim = Simulator(station, ctx)
    sim.AdvanceTo(0.5)
    x = station.GetOutputPort(ports.ARM_STATE_ESTIMATED).Eval(ctx)
    np.testing.assert_allclose(x[:11], q0, atol=2e-3)  # holds home
    assert station.GetOutputPort(ports.HAND_STATE).Eval(ctx)[0] == pytest.approx(0.10, abs=2e-3)
    # Each part of the chain follows its own coordinates of arm.position (order base x, y, yaw, torso, arm).
    q1 = q0 + np.array([0.15, -0.1, 0.2, 0.05, 0.2, 0, 0, 0, 0, 0, -0.3])
    station.GetInputPort(ports.ARM_POSITION).FixValue(ctx, q1)
    sim.AdvanceTo(2.0)
    x = station.GetOutputPort(ports.ARM_STATE_ESTIMATED).Eval(ctx)
    np.testing.assert_allclose(x[:11], q1, atol=3e-3)
    plant = station.GetSubsystemByName("plant")
    pc = plant.GetMyContextFromRoot(ctx)
    np.testing.assert_allclose(plant.GetPositions(pc)[station.tiago.q_indices(plant)], x[:11], atol=1e-12)


def test_tiago_planning_world_kinematics_match_drake_and_weight_the_base(tiago_world):
    from h2a_drake.planning.distance_field import RobotSpheres, batch_kinematics
    from h2a_drake.planning.kinematics import ik_dls, pose_error
    from h2a_drake.robots.kinds import TIAGO_IK_JOINT_WEIGHTS

    w = tiago_world
    assert (w.kind, w.dof) == ("tiago", 11)
    kin = batch_kinematics(w)
    assert kin.joint_names == JOINT_NAMES
    np.testing.assert_array_equal(kin.joint_weights, TIAGO_IK_JOINT_WEIGHTS)
    rng = np.random.default_rng(0)
    lo, hi = w.joint_limits()
    Q = rng.uniform(np.maximum(lo, -1.0), np.minimum(hi, 1.0), (5, 11))
    plant = w.plant
    for q, X in zip(Q, kin.tcp_pose(Q)):
        ctx = w.checker.UpdatePositions(w.full_q(q))
        X_d = plant.CalcRelativeTransform(ctx, plant.world_frame(), w.handles.ee_frame).GetAsMatrix4()
        np.testing.assert_allclose(X, X_d, atol=1e-9)
    # The base's geometry is kept in the spheres (it moves), riding on the yaw link 3.
    spheres = RobotSpheres.from_world(w, kin)
    assert kin.body_link["base_link"] == 3 and np.any(spheres.link == 3)
    # With the weights, a target within the arm's reach is reached with the base moving less.
    X_t = kin.tcp_pose(Q_HOME[None])
    X_t[:, 0, 3] += 0.15
    q_w, r_w = ik_dls(kin, X_t, Q_HOME[None], joint_weights=kin.joint_weights)
    q_u, r_u = ik_dls(kin, X_t, Q_HOME[None])
    assert r_w[0] < 1e-3 and r_u[0] < 1e-3
    assert np.linalg.norm(q_w[0, :2]) < 0.75 * np.linalg.norm(q_u[0, :2])
    assert pose_error(kin.tcp_pose(q_w), X_t)[1][0] < 1e-3


def test_panda_world_is_unchanged_by_the_robot_kinds():
    from h2a_drake.planning.collision_world import build_collision_world
    from h2a_drake.planning.distance_field import batch_kinematics

    w = build_collision_world(None)
    assert (w.kind, w.dof) == ("panda", 7)
    kin = batch_kinematics(w)
    assert kin.joint_weights is None and kin.num_joints == 7


def test_tiago_free_motion_drives_the_base_within_its_limits(tiago_world):
    from h2a_drake.planning.trajopt import TrajOptParams, plan_free_motion
    from h2a_drake.robots.kinds import TIAGO_MAX_VELOCITY

    q1 = Q_HOME.copy()
    q1[:3] += [0.4, 0.1, 0.3]
    params = TrajOptParams()
    r = plan_free_motion(tiago_world, Q_HOME, q1, params)
    assert r.success, r.reason
    np.testing.assert_allclose(r.q[-1], q1, atol=1e-6)
    v = np.diff(r.q, axis=0) / np.diff(r.t)[:, None]
    assert np.all(np.abs(v).max(axis=0) <= TIAGO_MAX_VELOCITY * params.velocity_scale * 1.05 + 1e-6)
    np.testing.assert_allclose(TIAGO_MAX_VELOCITY, tiago_world.plant.GetVelocityUpperLimits()[tiago_world.arm_q_indices])
    with pytest.raises(H2AError, match="must be 11 finite joint values"):
        plan_free_motion(tiago_world, Q_HOME[:7], q1, params)


def test_app_systems_take_the_chain_size_and_the_wide_prior(tiago_s1):
    from h2a_drake.app import AppConfig, config_for_robot, prior_path
    from h2a_drake.systems.executor import Executor, ExecutorParams
    from h2a_drake.systems.kinematic_trajectory_optimizer import (
        KinematicTrajectoryOptimizer,
        KinematicTrajectoryOptimizerParams,
    )
    from h2a_drake.robots.kinds import motion_limits
    from h2a_drake.tasks import get_task
    from h2a_drake.tasks.base import PhaseType

    config = config_for_robot(AppConfig(), tiago_s1)
    assert config.hand == "wide"
    for ph in get_task(tiago_s1.task).skeleton:
        if ph.type == PhaseType.AGENT_OBJECT:
            assert prior_path(config, tiago_s1.task, ph).name == "wide_agent_object"
        elif ph.type == PhaseType.OBJECT_OBJECT:  # the very files the Panda loads
            assert prior_path(config, tiago_s1.task, ph) == prior_path(AppConfig(), tiago_s1.task, ph)
    v, a, j = motion_limits("tiago")
    ex = Executor(ExecutorParams(num_joints=11, max_velocity=tuple(v), max_acceleration=tuple(a), max_jerk=tuple(j)))
    assert ex.GetInputPort(ports.ARM_STATE_ESTIMATED).size() == 22 and ex.GetOutputPort(ports.ARM_POSITION).size() == 11
    with pytest.raises(ValueError, match="need 11 positive joint limits"):
        Executor(ExecutorParams(num_joints=11))
    kto = KinematicTrajectoryOptimizer(KinematicTrajectoryOptimizerParams(robot="tiago"))
    assert kto.GetInputPort(ports.ARM_STATE_ESTIMATED).size() == 22


def test_a_mug_in_the_tiago_gripper_counts_as_held_by_the_robot():
    """The hang's success check asks whether the mug still touches the robot: on TIAGo that is any of its four
    instances (it counted only the Panda's, so a mug hanging on a branch with TIAGo's gripper on it passed)."""
    from pydrake.math import RigidTransform

    from h2a_drake.robots.kinds import robot_model_instances
    from h2a_drake.station import MakeStation
    from h2a_drake.tasks import get_task

    scenario = load_scenario(DIAGRAMS_DIR / "tiago_hang_mug_tree.scenarios.yaml", "S1")
    station = MakeStation(scenario, seed=0)
    plant = station.GetSubsystemByName("plant")
    names = {plant.GetModelInstanceName(m) for m in robot_model_instances(plant)}
    assert names == {"tiago_base", "tiago_torso", "tiago_arm", "tiago_hand"}
    ctx = station.CreateDefaultContext()
    pc = plant.GetMyContextFromRoot(ctx)
    task = get_task("hang_mug_tree")
    mug = plant.GetBodyByName("body", plant.GetModelInstanceByName("mug"))
    hand = plant.GetBodyByName("wide_base", plant.GetModelInstanceByName("tiago_hand"))
    plant.SetFreeBodyPose(pc, mug, RigidTransform(hand.EvalPoseInWorld(pc).translation()))
    outcome = task.check_success(plant, pc, scenario)
    assert outcome.details["distances"]["robot"] < 0.002
    assert not outcome.success and outcome.reason.startswith("still_held"), outcome
