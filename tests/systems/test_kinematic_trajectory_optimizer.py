"""The KinematicTrajectoryOptimizer system: fixed inputs, a forced event, a verified plan out."""

from __future__ import annotations

import numpy as np
from pydrake.perception import PointCloud

from h2a_drake.planning.collision_world import build_collision_world
from h2a_drake.planning.phases import PhaseRequest
from h2a_drake.planning.scenes import Q_LOW_REACH, blob_cloud, wall_cloud
from h2a_drake.systems.kinematic_trajectory_optimizer import KinematicTrajectoryOptimizer

Q_A = Q_LOW_REACH * np.array([-1, 1, 1, 1, 1, 1, 1])
Q_B = Q_LOW_REACH.copy()


def _cloud(points: np.ndarray) -> PointCloud:
    pc = PointCloud(len(points))
    pc.mutable_xyzs()[:] = points.T
    return pc


def _context(dut, scene, objects, q, request):
    context = dut.CreateDefaultContext()
    dut.GetInputPort("scene_cloud").FixValue(context, _cloud(scene))
    dut.GetInputPort("object_clouds").FixValue(context, objects)
    dut.GetInputPort("arm.state_estimated").FixValue(context, np.concatenate([q, np.zeros(7)]))
    dut.GetInputPort("plan_request").FixValue(context, request)
    return context


def test_plans_over_the_wall_then_an_interaction_path():
    rng = np.random.default_rng(0)
    wall = wall_cloud(rng, 20000)
    # A small object under the final interaction path: an obstacle except where the phase excludes it.
    q_end = Q_B.copy()
    q_end[1] += 0.15  # lowers the TCP from z 0.17 to 0.07 m at (0.47, 0.40)
    block = blob_cloud(rng, (0.475, 0.40, 0.05), (0.03, 0.03, 0.04), 600)  # top at 0.09 m: the fingers enter it
    dut = KinematicTrajectoryOptimizer()
    assert dut.GetOutputPort("plan").Eval(dut.CreateDefaultContext()).reason == "not planned yet"
    request = [PhaseRequest("reach", "free", [Q_B], hand_width=0.08),
               PhaseRequest("touch", "interaction", np.linspace(Q_B, q_end, 5), hand_width=0.02, exclude=("block",))]
    context = _context(dut, wall, {"block": block}, Q_A, request)
    dut.ExecuteForcedEvents(context)
    plan = dut.GetOutputPort("plan").Eval(context)
    assert plan.success, plan.reason
    assert [p.name for p in plan.phases] == ["reach", "touch"]
    assert [w for _, w in plan.hand_schedule()] == [0.08, 0.02]
    traj = plan.joint_trajectory()
    assert np.allclose(traj.value(traj.start_time()).ravel(), Q_A, atol=1e-6)
    assert np.allclose(traj.value(traj.end_time()).ravel(), q_end, atol=1e-6)
    world = build_collision_world(wall)
    assert np.all(world.collision_free(plan.phases[0].q))
    # Without the exclusion the block is an obstacle to the interaction path.
    request[1] = PhaseRequest("touch", "interaction", np.linspace(Q_B, q_end, 5), hand_width=0.02)
    context = _context(dut, wall, {"block": block}, Q_A, request)
    dut.ExecuteForcedEvents(context)
    plan = dut.GetOutputPort("plan").Eval(context)
    assert not plan.success and plan.failed_phase == "touch" and plan.failed_constraint == "collision"
    assert "with the cloud" in plan.reason


def test_structured_failure_names_the_phase_and_constraint():
    rng = np.random.default_rng(0)
    wall = wall_cloud(rng, 20000)
    q_in = Q_LOW_REACH.copy()
    q_in[0] = 0.0  # the hand inside the wall
    dut = KinematicTrajectoryOptimizer()
    context = _context(dut, wall, {}, Q_A, [PhaseRequest("reach", "free", [q_in])])
    dut.ExecuteForcedEvents(context)
    plan = dut.GetOutputPort("plan").Eval(context)
    assert not plan.success
    assert plan.failed_phase == "reach" and plan.failed_constraint == "goal"
    assert "phase reach" in plan.reason and "in collision" in plan.reason


def test_an_object_object_target_is_the_tools_to_touch_not_the_robots():
    # HangMugTree S1 seed 1 (session 4): the hand swept 2.6 cm into the tree while the mug went onto a branch,
    # because the hang excluded the tree from every check. The same block as above: the fingers enter it.
    rng = np.random.default_rng(0)
    wall = wall_cloud(rng, 20000)
    q_end = Q_B.copy()
    q_end[1] += 0.15
    block = blob_cloud(rng, (0.475, 0.40, 0.05), (0.03, 0.03, 0.04), 600)
    dut = KinematicTrajectoryOptimizer()
    request = [PhaseRequest("reach", "free", [Q_B], hand_width=0.08),
               PhaseRequest("hang", "interaction", np.linspace(Q_B, q_end, 5), hand_width=0.02,
                            exclude=("block",), robot_exclude=())]
    context = _context(dut, wall, {"block": block}, Q_A, request)
    dut.ExecuteForcedEvents(context)
    plan = dut.GetOutputPort("plan").Eval(context)
    assert not plan.success and plan.failed_phase == "hang" and plan.failed_constraint == "collision"
    assert "the robot itself runs into block" in plan.reason
    # Where the tool settles the hand comes close to the target: checked only up to waypoint 2 (TCP 12 cm
    # up, the fingertips above the block's top), the same path plans.
    request[1] = PhaseRequest("hang", "interaction", np.linspace(Q_B, q_end, 5), hand_width=0.02,
                              exclude=("block",), robot_exclude=(), robot_check_until=2)
    context = _context(dut, wall, {"block": block}, Q_A, request)
    dut.ExecuteForcedEvents(context)
    plan = dut.GetOutputPort("plan").Eval(context)
    assert plan.success, plan.reason
    # Stopped 6 cm above it the fingers stay clear: the phase plans.
    q_short = Q_B.copy()
    q_short[1] += 0.06
    request[1] = PhaseRequest("hang", "interaction", np.linspace(Q_B, q_short, 5), hand_width=0.02,
                              exclude=("block",), robot_exclude=())
    context = _context(dut, wall, {"block": block}, Q_A, request)
    dut.ExecuteForcedEvents(context)
    plan = dut.GetOutputPort("plan").Eval(context)
    assert plan.success, plan.reason


def test_a_refused_composition_falls_to_the_next_alternative():
    # The requested interaction path lowers the fingers into a block; the first alternative does the same,
    # the second stays above it: the plan is the second alternative's, with both refusals recorded.
    rng = np.random.default_rng(2)
    block = blob_cloud(rng, (0.475, 0.40, 0.05), (0.03, 0.03, 0.04), 600)
    q_end = Q_B.copy()
    q_end[1] += 0.15
    into = [PhaseRequest("touch", "interaction", np.linspace(Q_B, q_end, 5), hand_width=0.02)]
    above = [PhaseRequest("touch", "interaction", np.linspace(Q_B, Q_B + [0, 0.02, 0, 0, 0, 0, 0], 3), hand_width=0.02)]
    dut = KinematicTrajectoryOptimizer()
    context = _context(dut, np.zeros((0, 3)), {"block": block}, Q_B, into)
    dut.GetInputPort("plan_alternatives").FixValue(context, [into, above])
    dut.ExecuteForcedEvents(context)
    plan = dut.GetOutputPort("plan").Eval(context)
    assert plan.success and plan.candidate == 2
    assert len(plan.refused) == 2 and all("collides" in r for r in plan.refused)
    # None plans: the requested composition's failure, with the alternatives' reasons.
    context = _context(dut, np.zeros((0, 3)), {"block": block}, Q_B, into)
    dut.GetInputPort("plan_alternatives").FixValue(context, [into])
    dut.ExecuteForcedEvents(context)
    plan = dut.GetOutputPort("plan").Eval(context)
    assert not plan.success and plan.candidate == 0 and plan.failed_phase == "touch" and len(plan.refused) == 1
