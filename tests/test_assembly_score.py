"""Batched kinematics, IK residuals, assembly Γ and the score S (h2a_drake.planning)."""

from __future__ import annotations

import dataclasses as dc

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from h2a_drake.errors import H2AError
from h2a_drake.planning.assembly import Segment, assemble, segment_targets
from h2a_drake.planning.collision_world import build_collision_world
from h2a_drake.planning.distance_field import DistanceField, RobotSpheres, SceneClearance, batch_kinematics
from h2a_drake.planning.ik import forward_kinematics, make_planning_model, solve_pose_ik
from h2a_drake.planning.kinematics import ik_dls, rotation_log
from h2a_drake.planning.scenes import blob_cloud, table_cloud
from h2a_drake.planning.score import ScoreParams, objects_moved_before, score, self_collision
from h2a_drake.robots.panda import Q_HOME

R_DOWN = RotationMatrix(RollPitchYaw(np.pi, 0.0, 0.0)).matrix()  # TCP approach axis pointing down


def _pose(R, p):
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, p
    return X


@pytest.fixture(scope="module")
def setup():
    rng = np.random.default_rng(0)
    table = table_cloud(rng, 20000)
    cup = blob_cloud(rng, (0.5, -0.2, 0.05), (0.04, 0.04, 0.05), 2000)
    bowl = blob_cloud(rng, (0.5, 0.25, 0.04), (0.07, 0.07, 0.04), 3000)
    world = build_collision_world(np.vstack([table, cup, bowl]))
    kin = batch_kinematics(world)
    spheres = RobotSpheres.from_world(world, kin)
    scene = SceneClearance(table, {"cup": cup, "bowl": bowl})
    X_WO = {"cup": RigidTransform([0.5, -0.2, 0.0]), "bowl": RigidTransform([0.5, 0.25, 0.0])}
    return world, kin, spheres, scene, X_WO


def test_batched_fk_and_jacobian_match_drake(setup):
    _, kin, *_ = setup
    model = make_planning_model()
    rng = np.random.default_rng(1)
    Q = rng.uniform(kin.lower, kin.upper, (6, 7))
    X = kin.tcp_pose(Q)
    for q, Xq in zip(Q, X):
        assert np.allclose(forward_kinematics(model, q).GetAsMatrix4(), Xq, atol=1e-9)
    X0, J = kin.tcp_jacobian(Q[:1])
    for k in range(7):
        dq = np.zeros(7)
        dq[k] = 1e-6
        X1 = kin.tcp_pose(Q[:1] + dq)
        assert np.allclose(J[0, 3:, k], (X1[0, :3, 3] - X0[0, :3, 3]) / 1e-6, atol=1e-5)
        assert np.allclose(J[0, :3, k], rotation_log(X1[0, :3, :3] @ X0[0, :3, :3].T) / 1e-6, atol=1e-5)


def test_ik_residual_is_zero_when_reachable_and_large_off_the_workspace(setup):
    _, kin, *_ = setup
    model = make_planning_model()
    reachable = RigidTransform(RotationMatrix(R_DOWN), [0.5, 0.1, 0.3])
    far = RigidTransform(RotationMatrix(R_DOWN), [1.6, 0.0, 0.3])
    q, ok, residual = solve_pose_ik(model, reachable, Q_HOME)
    assert ok and residual < 5e-3  # within its tolerances: a 1 mm box per axis and 1°
    q, ok, residual = solve_pose_ik(model, far, Q_HOME, num_restarts=2)
    assert not ok and residual > 0.5
    qd, rd = ik_dls(kin, np.stack([reachable.GetAsMatrix4(), far.GetAsMatrix4()]), np.tile(Q_HOME, (2, 1)))
    assert rd[0] < 1e-3 and rd[1] > 0.5
    assert np.all(qd >= kin.lower) and np.all(qd <= kin.upper)


def _composition(M=8, H=6, rng=None, pour_offset=(0.0, -0.12, 0.2)):
    rng = rng or np.random.default_rng(0)
    X_AE = np.array([[_pose(R_DOWN, [0, 0, 0.25 - 0.15 * h / (H - 1) + rng.normal(0, 0.003)]) for h in range(H)]
                     for _ in range(M)])
    X_BA = np.array([[_pose(RotationMatrix.MakeXRotation(1.2 * h / (H - 1)).matrix(), pour_offset) for h in range(H)]
                     for _ in range(M)])
    return [Segment("grasp", "agent_object", "cup", X_AE), Segment("pour", "object_object", "cup", X_BA, target="bowl")]


def test_assembly_composes_object_object_targets_with_the_grasp(setup):
    _, kin, _, _, X_WO = setup
    segs = _composition()
    a = assemble(segs, X_WO, kin, Q_HOME)
    X_WB = X_WO["bowl"].GetAsMatrix4()
    X_AE_last = segs[0].X_rel[:, -1]
    expected = X_WB[None, None] @ segs[1].X_rel @ X_AE_last[:, None]
    assert np.allclose(a.X_WE[1], expected)
    # IK reached every waypoint, within limits, and consecutive waypoints stay close (warm start).
    for q, r in zip(a.q, a.residual):
        assert r.max() < 2e-3
        assert np.all(q >= kin.lower) and np.all(q <= kin.upper)
        assert np.abs(np.diff(q, axis=1)).max() < 0.6
    assert np.allclose(kin.tcp_pose(a.q[1][:, -1]), a.X_WE[1][:, -1], atol=5e-3)
    assert len(a.connections) == 2 and np.allclose(a.connections[1][0], a.q[0][:, -1])


def test_assembly_rejects_a_pour_without_a_grasp(setup):
    _, kin, _, _, X_WO = setup
    segs = _composition()
    with pytest.raises(H2AError, match="grasps"):
        segment_targets(segs[1:], X_WO)
    with pytest.raises(H2AError, match="no pose"):
        segment_targets(segs, {"cup": X_WO["cup"]})


def test_score_ranks_collisions_and_unreachable_particles_worse(setup):
    _, kin, spheres, scene, X_WO = setup
    good = _composition(M=4)
    # Pouring 5 cm into the table top.
    low = _composition(M=4, pour_offset=(0.0, -0.12, -0.0))
    # Pouring from 1.5 m away: unreachable.
    far = _composition(M=4, pour_offset=(1.2, 0.0, 0.3))
    segs = [Segment(s.name, s.kind, s.tool, np.concatenate([s.X_rel, l.X_rel, f.X_rel]), s.target)
            for s, l, f in zip(good, low, far)]
    a = assemble(segs, X_WO, kin, Q_HOME)
    s = score(a, kin, spheres, scene, ScoreParams())
    assert s.total.shape == (12,)
    assert np.all(s.terms["collision"][:4] == 0.0) and np.all(s.terms["collision"][4:8] > 0.0)
    assert np.all(s.terms["ik"][8:] > 10 * s.terms["ik"][:4].max())
    assert s.total[:4].max() < s.total[4:].min()
    rep = s.particle_report(5)
    assert set(rep) == {"total", "ik", "collision", "joint_limit", "connection"}
    assert s.worst_term(9) == "ik" and s.worst_term(5) == "collision"


def test_distance_field_distances():
    pts = np.array([[0.0, 0.0, 0.0]])
    f = DistanceField.from_points(pts, 0.01, margin=0.2)
    d = f(np.array([[0.1, 0.0, 0.0], [0.0, 0.05, 0.0], [5.0, 0.0, 0.0]]))
    assert abs(d[0] - 0.095) < 0.011 and abs(d[1] - 0.045) < 0.011 and d[2] >= 0.2
    # Outside the grid: the distance to the points' box (5 m here), for one point as for many.
    assert float(f(np.array([5.0, 0.0, 0.0]))) == pytest.approx(5.0) and f(np.array([5.0, 0.0, 0.0])).shape == ()
    assert f(np.zeros((2, 0, 3))).shape == (2, 0)


def test_a_placed_object_is_a_later_segment_s_target_where_it_was_placed():
    """PrepareTable: bowl onto the plate, then box into the bowl, which is on the plate by then."""
    rng = np.random.default_rng(0)
    M, H = 3, 4

    def rel(shift):
        X = np.tile(np.eye(4), (M, H, 1, 1))
        X[..., :3, 3] = shift + 0.01 * rng.standard_normal((M, 1, 3))
        return X

    X_WO = {k: RigidTransform([x, 0.0, 0.0]).GetAsMatrix4() for k, x in (("bowl", 0.3), ("plate", 0.6), ("box", 0.0))}
    segs = [Segment("grasp_bowl", "agent_object", "bowl", rel(np.array([0.0, 0.0, 0.1]))),
            Segment("bowl_on_plate", "object_object", "bowl", rel(np.array([0.0, 0.0, 0.02])), "plate"),
            Segment("grasp_box", "agent_object", "box", rel(np.array([0.0, 0.0, 0.1]))),
            Segment("box_in_bowl", "object_object", "box", rel(np.array([0.0, 0.0, 0.05])), "bowl")]
    targets, _ = segment_targets(segs, X_WO)
    X_W_bowl_placed = X_WO["plate"] @ segs[1].X_rel[:, -1]  # (M,4,4), per particle
    expected = X_W_bowl_placed[:, None] @ segs[3].X_rel @ segs[2].X_rel[:, -1][:, None]
    assert np.allclose(targets[3], expected)
    assert np.abs(targets[3][..., 0, 3] - 0.6).max() < 0.05  # over the plate, not the bowl's first place (0.3)


def _cup_and_bowl(rng, bowl_z: float):
    """(table, cup, bowl, their SceneClearance): a cup blob on the table, a bowl blob centred ``bowl_z`` up."""
    table = table_cloud(rng, 20000)
    cup = blob_cloud(rng, (0.5, -0.2, 0.05), (0.04, 0.04, 0.05), 2000)
    bowl = blob_cloud(rng, (0.5, 0.25, bowl_z), (0.07, 0.07, 0.04), 3000)
    return table, cup, bowl, SceneClearance(table, {"cup": cup, "bowl": bowl})


def test_an_object_an_earlier_segment_placed_is_an_obstacle_where_it_was_placed_not_where_it_was_seen(setup):
    """PrepareTable OOD seed 102: S scored the hand putting the box into the bowl against the bowl where perception
    had seen it, not on the plate where the first stack put it, and the trajectory optimiser then found the finger
    in the placed bowl. Here the cup is put 20 cm over the bowl, and the hand then comes down onto the bowl
    through where the cup now is."""
    _, kin, spheres, _, X_WO = setup
    rng = np.random.default_rng(3)
    table, cup, _, scene = _cup_and_bowl(rng, bowl_z=0.04)
    M, H = 4, 6
    grasp_cup, pour = _composition(M=M, H=H, rng=rng, pour_offset=(0.0, 0.0, 0.2))
    pour = Segment(pour.name, pour.kind, pour.tool, pour.X_rel[:, :1].repeat(H, axis=1), pour.target)  # held still
    grasp_bowl = Segment("grasp_bowl", "agent_object", "bowl", grasp_cup.X_rel.copy())  # from 25 cm down to 10 cm
    assembly = assemble([grasp_cup, pour, grasp_bowl], X_WO, kin, Q_HOME)
    moved = objects_moved_before(assembly, X_WO)
    assert [set(m) for m in moved] == [set(), set(), {"cup"}]
    # The cup's motion takes its observed cloud to where the pour left it: over the bowl, 20 cm up.
    T = moved[2]["cup"]
    placed = X_WO["bowl"].GetAsMatrix4() @ pour.X_rel[:, -1]
    assert np.allclose(T @ X_WO["cup"].GetAsMatrix4(), placed)
    # Read through its motion, the cup's field is the field of its moved cloud (to the 2 cm grid), per particle.
    p = placed[:, None, :3, 3] + rng.normal(0.0, 0.03, (M, 50, 3))
    d_moved = scene(p, ("bowl",), {"cup": T})
    for m in range(M):
        there = SceneClearance(table, {"cup": cup @ T[m, :3, :3].T + T[m, :3, 3]})
        assert np.abs(d_moved[m] - there(p[m])).max() <= 0.02
    assert np.all(scene(p, ("bowl",)) > 0.1)  # where it was seen, the cup is far from all of them
    with_moved = score(assembly, kin, spheres, scene, ScoreParams(), moved=moved)
    without = score(assembly, kin, spheres, scene, ScoreParams())
    assert np.all(with_moved.terms["collision"] > without.terms["collision"] + 0.05)
    assert np.all(with_moved.terms["ik"] == without.terms["ik"])


def test_the_hand_may_not_hit_an_object_object_target(setup):
    # The target is the tool's to touch (the overlap term judges that), never the hand's or the arm's:
    # HangMugTree's hand swept 2.6 cm into the tree while the mug went onto a branch. Here the bowl stands on a
    # shelf 0.3 m up, clear of the table, and the pour's hand path runs down through it.
    _, kin, spheres, _, X_WO = setup
    _, _, _, scene = _cup_and_bowl(np.random.default_rng(1), bowl_z=0.35)
    X_WO = {**X_WO, "bowl": RigidTransform([0.5, 0.25, 0.31])}
    above = _composition(M=2, pour_offset=(0.0, 0.0, 0.1))  # the TCP 0.51–0.66 m up: over the bowl
    through = _composition(M=2, pour_offset=(0.0, 0.0, -0.1))  # the TCP 0.31–0.46 m up: through it
    segs = [Segment(s.name, s.kind, s.tool, np.concatenate([a.X_rel, t.X_rel]), s.target)
            for s, a, t in zip(above, above, through)]
    s = score(assemble(segs, X_WO, kin, Q_HOME), kin, spheres, scene, ScoreParams())
    assert np.all(s.terms["collision"][:2] == 0.0)
    assert np.all(s.terms["collision"][2:] > 0.2)


def test_the_self_collision_term_is_drakes_check_of_the_robot_alone(setup):
    _, kin, spheres, scene, X_WO = setup
    alone = build_collision_world(None)
    folded = np.array(Q_HOME, float)
    folded[5] = 0.0  # the wrist bent straight: the fingers in panda_link5
    assert alone.collision_free(np.asarray(Q_HOME, float)) and not alone.collision_free(folded)
    a = assemble(_composition(M=3, H=6), X_WO, kin, Q_HOME)
    assert self_collision(a, alone.collision_free, 4).tolist() == [0.0, 0.0, 0.0]
    # Stride 4 over two segments of 6 checks waypoints 0, 4 and 5 of each: 6 in all.
    a.q[0][1, 4] = folded
    a.q[1][2, 1] = folded  # between the checked waypoints: seen at stride 1 only
    assert np.allclose(self_collision(a, alone.collision_free, 4), [0.0, 1 / 6, 0.0])
    assert np.allclose(self_collision(a, alone.collision_free, 1), [0.0, 1 / 12, 1 / 12])
    with pytest.raises(ValueError, match="self_stride"):
        self_collision(a, alone.collision_free, 0)
    # In S, weighted by w_self; without a check there is no such term.
    s = score(a, kin, spheres, scene, ScoreParams(w_self=2.0), self_free=alone.collision_free)
    s0 = score(a, kin, spheres, scene, ScoreParams())
    assert "self_collision" not in s0.terms and "self_collision" not in s0.weights
    assert np.allclose(s.total - s0.total, 2.0 * np.array([0.0, 1 / 6, 0.0]))
    assert s.particle_report(1)["self_collision"] == pytest.approx(1 / 6)


def test_a_self_collision_is_reported_by_its_pair_of_bodies():
    alone = build_collision_world(None)
    folded = np.array(Q_HOME, float)
    folded[5] = 0.0
    report = alone.collision_report(folded)
    assert "panda_leftfinger with panda_link5" in report and "the cloud" not in report
    assert alone.collision_report(np.asarray(Q_HOME, float)) == "no collision"


def test_finger_spheres_close_with_the_hand():
    """Spheres built at one opening, moved to another, are those of the robot built at the other."""
    from h2a_drake.planning.collision_world import CollisionWorldParams

    wide = build_collision_world(None)  # 8 cm
    narrow = build_collision_world(None, CollisionWorldParams(finger_width=0.03))
    kw, kn = batch_kinematics(wide), batch_kinematics(narrow)
    sw, sn = RobotSpheres.from_world(wide, kw), RobotSpheres.from_world(narrow, kn)
    assert sw.width == 0.08 and sn.width == 0.03
    moving = np.any(sw.open_L != 0.0, axis=1)
    assert 0 < moving.sum() < len(sw.r) and np.all(sw.link[moving] == 7)  # the fingers only, on link 7
    q = np.random.default_rng(2).uniform(kw.lower, kw.upper, (20, 7))
    X = kw.link_poses(q)
    assert np.allclose(sw.centres(X, np.full(20, 0.03)), sn.centres(kn.link_poses(q)), atol=1e-12)
    assert np.array_equal(sw.centres(X, np.full(20, 0.08)), sw.centres(X))
    with pytest.raises(ValueError, match="open"):
        RobotSpheres(sw.link, sw.p_L, sw.r).centres(X, np.full(20, 0.03))


def test_a_carried_tool_s_segment_scores_the_fingers_closed_on_it(setup):
    """Something between the open fingers of a hand that holds a tool is where the closed fingers are."""
    _, kin, spheres, _, X_WO = setup
    a = assemble(_composition(M=3, H=6), X_WO, kin, Q_HOME)
    # A pin of points at each particle's TCP at the third waypoint of the grasp's approach and of the pour.
    X = np.concatenate([a.X_WE[0][:, 2], a.X_WE[1][:, 2]])
    pin = (X[:, None, :3, 3] + np.random.default_rng(3).normal(0.0, 0.002, (6, 50, 3))).reshape(-1, 3)
    scene = SceneClearance(np.zeros((0, 3)), {"pin": pin})
    params = ScoreParams()
    closed = {"cup": np.full(3, 0.01)}
    assert np.all(score(a, kin, spheres, scene, params, held_widths=closed).terms["collision"]
                  > score(a, kin, spheres, scene, params).terms["collision"])
    # The grasp segment approaches with the fingers open: the held width is not applied to it.
    grasp = dc.replace(a, segments=a.segments[:1], X_WE=a.X_WE[:1], q=a.q[:1], residual=a.residual[:1],
                       connections=a.connections[:1])
    assert np.array_equal(score(grasp, kin, spheres, scene, params).total,
                          score(grasp, kin, spheres, scene, params, held_widths=closed).total)
