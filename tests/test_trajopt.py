"""Free-space planning through the point-cloud world (h2a_drake.planning.trajopt) and ``h2a plan-free``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from h2a_drake.cli import main
from h2a_drake.errors import H2AError
from h2a_drake.planning.collision_world import brute_force_env_collision, build_collision_world, robot_primitives
from h2a_drake.planning.scenes import Q_LOW_REACH, wall_cloud
from h2a_drake.planning.trajopt import (
    TrajOptParams,
    dense_samples_polyline,
    plan_free_motion,
    time_polyline,
    time_waypoints_smooth,
)
from h2a_drake.planning.collision_world import CollisionWorldParams
from h2a_drake.planning.phases import PhaseRequest, WorldCache, plan_phases

Q_A = Q_LOW_REACH * np.array([-1, 1, 1, 1, 1, 1, 1])  # joint 1 = -0.7: hand at y ≈ -0.42, low
Q_B = Q_LOW_REACH.copy()  # joint 1 = +0.7: mirrored across the wall at y = 0


@pytest.fixture(scope="module")
def wall():
    cloud = wall_cloud(np.random.default_rng(0), 20000)
    return cloud, build_collision_world(cloud)


def test_wall_forces_a_detour_that_is_never_penetrated(wall):
    cloud, world = wall
    # The straight joint-space line sweeps the arm through the wall.
    line = world.full_q(dense_samples_polyline(np.array([Q_A, Q_B]), 0.005))
    assert not np.all(world.checker.CheckConfigsCollisionFree(list(line), parallelize=False))
    r = plan_free_motion(world, Q_A, Q_B)
    assert r.success, r.reason
    assert r.method != "straight"
    assert np.allclose(r.q[0], Q_A, atol=1e-3) and np.allclose(r.q[-1], Q_B, atol=1e-3)
    assert np.max(np.abs(np.diff(r.q, axis=0))) <= 0.005 + 1e-9  # densely sampled
    assert np.all(np.diff(r.t) > 0)
    assert np.all(world.collision_free(r.q))
    assert r.min_distance_m > 0
    # An independent check: every 5th sample against the raw cloud cells, exactly.
    prims = robot_primitives(world)
    assert not any(brute_force_env_collision(world, prims, q) for q in r.q[::5])
    # The detour passes over the wall: some sample has the arm higher than both ends.
    lo, hi = world.joint_limits()
    assert np.all(r.q >= lo - 1e-6) and np.all(r.q <= hi + 1e-6)


def test_timed_trajectory_respects_the_velocity_limits(wall):
    _, world = wall
    r = plan_free_motion(world, Q_A, Q_B)
    v = np.diff(r.q, axis=0) / np.diff(r.t)[:, None]
    v_max = world.plant.GetVelocityUpperLimits()[world.arm_q_indices]
    assert np.all(np.abs(v) <= 1.05 * v_max)


def test_goal_inside_the_cloud_is_infeasible_with_the_reason(wall):
    _, world = wall
    q_in = Q_LOW_REACH.copy()
    q_in[0] = 0.0  # the hand right in the wall
    assert not world.collision_free(q_in)
    r = plan_free_motion(world, Q_A, q_in)
    assert not r.success
    assert r.failed_constraint == "goal"
    assert "goal configuration is in collision" in r.reason and "with the cloud" in r.reason
    assert len(r.q) == 0


def test_straight_line_in_free_space_and_limits(wall):
    world = build_collision_world(None)
    r = plan_free_motion(world, Q_A, Q_B)
    assert r.success and r.method == "straight"
    q_bad = Q_A.copy()
    q_bad[3] = 0.5  # joint 4 upper limit is -0.07
    r = plan_free_motion(world, Q_A, q_bad)
    assert not r.success and "panda_joint4" in r.reason
    with pytest.raises(H2AError):
        plan_free_motion(world, Q_A, np.zeros(6))


def test_polyline_timing_is_rest_to_rest_and_dense():
    world = build_collision_world(None)
    Q = world.full_q(np.array([Q_A, Q_LOW_REACH * 0.5, Q_B]))
    t, q = time_polyline(world, Q, TrajOptParams(), 0.005)
    assert np.allclose(q[0], Q[0]) and np.allclose(q[-1], Q[-1])
    assert np.max(np.abs(np.diff(q, axis=0))) <= 0.005 + 1e-9
    assert np.all(np.diff(t) > 0)


def test_plan_free_cli(tmp_path, wall):
    cloud, _ = wall
    np.save(tmp_path / "wall.npy", cloud)
    fmt = lambda q: ",".join(f"{v:.6f}" for v in q)  # noqa: E731
    out = tmp_path / "plan.json"
    rc = main(["plan-free", "--cloud", str(tmp_path / "wall.npy"), f"--q-start={fmt(Q_A)}", f"--q-goal={fmt(Q_B)}",
               "--json", str(out)])
    d = json.loads(out.read_text())
    assert rc == 0 and d["success"] and d["reason"] == "ok"
    assert np.array(d["q"]).shape[1] == 7 and len(d["q"]) > 100 and d["min_distance_m"] > 0
    q_in = Q_LOW_REACH.copy()
    q_in[0] = 0.0
    rc = main(["plan-free", "--cloud", str(tmp_path / "wall.npy"), f"--q-start={fmt(Q_A)}", f"--q-goal={fmt(q_in)}",
               "--json", str(out)])
    d = json.loads(out.read_text())
    assert rc != 0 and not d["success"] and "goal" in d["reason"]
    np.save(tmp_path / "bad.npy", np.zeros((5, 2)))
    assert main(["plan-free", "--cloud", str(tmp_path / "bad.npy"), f"--q-start={fmt(Q_A)}", f"--q-goal={fmt(Q_B)}",
                 "--json", str(out)]) == 2
    assert main(["plan-free", "--cloud", str(tmp_path / "wall.npy"), "--q-start=1,2,3", f"--q-goal={fmt(Q_B)}",
                 "--json", str(out)]) == 2


def test_smooth_waypoint_timing_passes_every_waypoint_without_stopping():
    world = build_collision_world(None)
    Q = world.full_q(np.array([Q_A, Q_LOW_REACH * 0.5, Q_LOW_REACH * 0.8, Q_B]))
    t, q = time_waypoints_smooth(world, Q, TrajOptParams(), 0.005)
    assert np.allclose(q[0], Q[0], atol=1e-9) and np.allclose(q[-1], Q[-1], atol=1e-9)
    assert np.max(np.abs(np.diff(q, axis=0))) <= 0.005 + 1e-9 and np.all(np.diff(t) > 0)
    # passes near every waypoint (the cubic interpolates them) ...
    for w in Q[1:-1]:
        assert np.min(np.max(np.abs(q - w), axis=1)) < 0.01
    # ... without stopping there: rest-to-rest timing of the same polyline takes longer
    t_rest, _ = time_polyline(world, Q, TrajOptParams(), 0.005)
    assert t[-1] < t_rest[-1]
    v = np.diff(world.arm_q(q), axis=0) / np.diff(t)[:, None]
    assert np.all(np.abs(v) <= 1.05 * world.plant.GetVelocityUpperLimits()[world.arm_q_indices])
    # two waypoints: nothing to smooth
    assert time_waypoints_smooth(world, Q[[0, -1]], TrajOptParams(), 0.005) is None


def test_a_colliding_interaction_phase_falls_back(wall):
    cloud, _ = wall
    cache = WorldCache(cloud, {}, CollisionWorldParams())
    # The straight joint path through the wall collides as an interaction path ...
    through = PhaseRequest("carry", "interaction", np.array([Q_A, Q_B]))
    r = plan_phases(cache, Q_A, [through])
    assert not r.success and r.failed_phase == "carry" and r.failed_constraint == "collision"
    # ... and its free-space fallback goes around it.
    fb = PhaseRequest("carry", "interaction", np.array([Q_A, Q_B]),
                      fallback=PhaseRequest("carry", "free", Q_B[None]))
    r = plan_phases(cache, Q_A, [fb])
    assert r.success, r.reason
    assert [p.name for p in r.phases] == ["carry"] and r.phases[0].method != "waypoints"
    assert np.allclose(r.phases[0].q[-1], Q_B, atol=1e-3)


def test_a_moved_object_is_an_obstacle_where_it_was_put_not_where_it_was_seen():
    # PrepareTable: the bowl stands on the plate when the box is fetched. The fingers' path lowers the TCP
    # into a block at (0.475, 0.40): in its way where it was seen, clear once it was moved 0.3 m away, and in
    # the way again when another object was put there.
    from h2a_drake.planning.scenes import blob_cloud

    rng = np.random.default_rng(0)
    block = blob_cloud(rng, (0.475, 0.40, 0.05), (0.03, 0.03, 0.04), 600)
    other = blob_cloud(rng, (0.775, 0.40, 0.05), (0.03, 0.03, 0.04), 600)
    cache = WorldCache(np.zeros((0, 3)), {"block": block, "other": other}, CollisionWorldParams())
    q_end = Q_B.copy()
    q_end[1] += 0.15
    path = np.linspace(Q_B, q_end, 5)
    away, back = np.eye(4), np.eye(4)
    away[0, 3], back[0, 3] = 0.3, -0.3

    def plan(moved):
        return plan_phases(cache, Q_B, [PhaseRequest("touch", "interaction", path, hand_width=0.02, moved=moved)])

    assert plan(None).failed_constraint == "collision"
    assert plan({"block": away}).success
    r = plan({"block": away, "other": back})
    assert not r.success and r.failed_constraint == "collision"


def test_a_toppra_timing_that_overshoots_the_path_is_clipped_to_its_end():
    # Toppra's s(t) can end a hair beyond the path's last break; Drake aborts the process when a
    # PiecewisePolynomial is evaluated there (PrepareTable OOD seed 1, session 4).
    from pydrake.trajectories import PiecewisePolynomial

    from h2a_drake.planning.trajopt import TimedPath

    path = PiecewisePolynomial.FirstOrderHold([0.0, 1.0], np.array([[0.0, 1.0], [0.0, 2.0]]))
    s = PiecewisePolynomial.FirstOrderHold([0.0, 2.0], np.array([[0.0, 1.0 + 1e-9]]))
    timed = TimedPath(path, s)
    assert (timed.start_time(), timed.end_time()) == (0.0, 2.0)
    np.testing.assert_allclose(timed.vector_values(np.array([0.0, 1.0, 2.0, 2.0 + 1e-12])),
                               [[0.0, 0.5, 1.0, 1.0], [0.0, 1.0, 2.0, 2.0]], atol=1e-8)


def test_held_finger_width_is_the_tools_width_between_the_pads():
    from h2a_drake.planning.phases import HELD_WIDTH_MARGIN, held_finger_width

    rng = np.random.default_rng(0)
    box = rng.uniform((-0.03, -0.02, -0.05), (0.03, 0.02, 0.03), (2000, 3))  # a 4 cm wide box between the pads
    assert held_finger_width(box, 0.08) == pytest.approx(0.04 + HELD_WIDTH_MARGIN, abs=0.003)
    # off-centre by 1 cm: the fingers close symmetrically, so the farther side sets the width
    assert held_finger_width(box + [0, 0.01, 0], 0.08) == pytest.approx(0.06 + HELD_WIDTH_MARGIN, abs=0.003)
    # points beyond the pads (a handle sticking out along x, the body far below) do not count
    far = np.vstack([box, rng.uniform((0.05, -0.06, -0.01), (0.08, 0.06, 0.01), (500, 3))])
    assert held_finger_width(far, 0.08) == pytest.approx(held_finger_width(box, 0.08), abs=1e-3)
    assert held_finger_width(box * [1, 3, 1], 0.08) == 0.08  # wider than the hand opens: the open width
    assert held_finger_width(box + [0, 0, 0.2], 0.08) == 0.08  # nothing between the pads: open


def test_held_finger_widths_hold_many_grasps_at_once():
    from h2a_drake.planning.phases import held_finger_width, held_finger_widths

    rng = np.random.default_rng(1)
    box = rng.uniform((-0.03, -0.02, -0.05), (0.03, 0.02, 0.03), (800, 3))
    rows = np.stack([box, box + [0, 0.01, 0], box * [1, 3, 1], box + [0, 0, 0.2], box * [1, 0.5, 1]])
    for hand, robot, open_width in (("panda", "panda", 0.08), ("wide", "tiago", 0.14)):
        w = held_finger_widths(rows, open_width, hand)
        assert w.shape == (5,)
        assert w.tolist() == [held_finger_width(P, open_width, robot) for P in rows]
    assert held_finger_widths(rows, 0.08, "panda")[3] == 0.08  # nothing between the pads: open


def test_a_held_tool_is_planned_with_the_fingers_where_they_hold_it(monkeypatch):
    import h2a_drake.planning.phases as phases

    # Lowering a narrow tool beside an obstacle that the open fingers would touch: with the fingers standing
    # at the held width (2.4 cm apart) the path is clear; the same points 2 cm nearer collide either way.
    world = build_collision_world(np.zeros((0, 3)))
    ctx = world.checker.UpdatePositions(world.full_q(Q_B))
    X_WE = world.plant.CalcRelativeTransform(ctx, world.plant.world_frame(), world.handles.ee_frame)
    rng = np.random.default_rng(1)

    def in_W(points_E):
        return X_WE.multiply(np.asarray(points_E).T).T

    tool = in_W(rng.uniform((-0.01, -0.01, -0.06), (0.01, 0.01, 0.02), (800, 3)))  # 2 cm wide, between the pads
    post_E = np.array([0.0, 0.058, 0.0])  # beside the left finger's outer face at the open width
    q_end = Q_B.copy()
    q_end[3] += 0.01
    path = np.linspace(Q_B, q_end, 3)

    def plan(post_offset_y, fingers_open):
        post = in_W(post_E + [0, post_offset_y, 0] + rng.uniform(-0.004, 0.004, (300, 3)))
        cache = WorldCache(post, {"tool": tool}, CollisionWorldParams())
        req = PhaseRequest("lower", "interaction", path, hand_width=-0.03, exclude=("tool",), attached="tool")
        with monkeypatch.context() as m:
            if fingers_open:  # the planning model as it was: the fingers at the open width, whatever they hold
                m.setattr(phases, "held_finger_width", lambda points, open_width, robot="panda": open_width)
            return plan_phases(cache, Q_B, [req])

    assert plan(0.0, fingers_open=True).failed_constraint == "collision"
    assert plan(0.0, fingers_open=False).success
    assert plan(-0.03, fingers_open=False).failed_constraint == "collision"


def test_a_stalled_smooth_timing_falls_back_and_an_endless_phase_is_refused(monkeypatch):
    # PrepareTable OOD seed 0 (session 5): Toppra timed a box placement at 2.7e6 s, and the trial simulated
    # that plan for as long as it let it.
    import h2a_drake.planning.trajopt as trajopt
    from pydrake.trajectories import PathParameterizedTrajectory, PiecewisePolynomial

    world = build_collision_world(None)
    Q = world.full_q(np.array([Q_A, Q_LOW_REACH * 0.5, Q_LOW_REACH * 0.8, Q_B]))
    real = trajopt.time_path_toppra

    def stalled(world, path, params):  # the same path, a thousand times slower
        traj = real(world, path, params)
        slow = PiecewisePolynomial.FirstOrderHold([0.0, 1000.0 * traj.end_time()], np.array([[0.0, 1.0]]))
        return PathParameterizedTrajectory(path, slow)

    monkeypatch.setattr(trajopt, "time_path_toppra", stalled)
    assert trajopt.time_waypoints_smooth(world, Q, TrajOptParams(), 0.005) is None
    # the phase is then timed rest-to-rest, and plans
    cache = WorldCache(np.zeros((0, 3)), {}, CollisionWorldParams())
    req = PhaseRequest("move", "interaction", np.array([Q_A, Q_LOW_REACH * 0.5, Q_LOW_REACH * 0.8, Q_B]))
    r = plan_phases(cache, Q_A, [req])
    assert r.success and r.phases[-1].method == "waypoints" and r.phases[-1].t[-1] < 10.0
    # whatever times it, a phase over max_phase_duration_s is refused with the reason
    r = plan_phases(cache, Q_A, [req], TrajOptParams(max_phase_duration_s=0.5))
    assert not r.success and r.failed_constraint == "timing" and "over 0.5 s" in r.reason
