"""The score's robot spheres and distance fields on TIAGo (h2a_drake.planning.distance_field): they must
see the arm's real contacts with the table and nothing else, so that the collision and connection terms of
S carry information (the torso's one 0.32 m bounding sphere, read against object fields that return a
constant 0.2 m outside their grids, once made every straight connection from home count as colliding)."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from scipy.spatial import cKDTree

from h2a_drake.planning.distance_field import DistanceField, RobotSpheres, SceneClearance, batch_kinematics, box_spheres
from h2a_drake.planning.kinematics import ik_dls
from h2a_drake.planning.scenes import blob_cloud
from h2a_drake.robots.tiago import Q_HOME

#: As in diagrams/tiago_pour_in_bowl.scenarios.yaml: the base on the floor 0.9 m behind x = 0, the table top
#: at z = 0 from x = 0.15 to 0.95.
X_WBASE = RigidTransform([-0.9, 0.0, -0.75])
TABLE_X = (0.15, 0.95)


def _table(rng, n=20000):
    return np.c_[rng.uniform(*TABLE_X, n), rng.uniform(-0.7, 0.7, n), 0.001 * rng.standard_normal(n) - 0.002]


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(0)
    table = _table(rng)
    cup = blob_cloud(rng, (0.45, 0.2, 0.045), (0.033, 0.033, 0.045), 1500)
    bowl = blob_cloud(rng, (0.55, -0.14, 0.03), (0.085, 0.085, 0.03), 2000)
    return table, {"container": cup, "bowl": bowl}


@pytest.fixture(scope="module")
def tiago(scene):
    from h2a_drake.planning.collision_world import CollisionWorldParams, build_collision_world

    table, objects = scene
    empty = build_collision_world(None, CollisionWorldParams(finger_width=0.14), X_WBase=X_WBASE, robot="tiago")
    kin = batch_kinematics(empty)
    world = build_collision_world(np.vstack([table, *objects.values()]), CollisionWorldParams(finger_width=0.14),
                                  X_WBase=X_WBASE, robot="tiago")
    return empty, world, kin, RobotSpheres.from_world(empty, kin)


def _clearance(kin, spheres, clearance, q, exclude=()):
    c = spheres.centres(kin.link_poses(np.atleast_2d(q)))
    return (clearance(c, exclude) - spheres.r[None]).min(axis=1)


def test_distance_field_outside_its_grid_is_a_growing_lower_bound():
    rng = np.random.default_rng(1)
    pts = blob_cloud(rng, (0.5, 0.0, 0.05), (0.04, 0.04, 0.05), 2000)
    f = DistanceField.from_points(pts, 0.02, margin=0.2)
    q = np.r_[rng.uniform(-2.0, 3.0, (4000, 3))]
    true = cKDTree(pts).query(q)[0]
    d = f(q)
    # Never more than the truth, up to the grid's quantisation (cell centres, within one cell).
    assert np.all(d <= true + f.resolution)
    outside = np.any((q < f.origin) | (q >= f.origin + f.resolution * np.array(f.dist.shape)), axis=1)
    assert outside.sum() > 3000 and np.all(d[outside] >= f.far)
    # Far away it reads about the true distance, not the margin.
    far = outside & (true > 1.0)
    assert np.all(d[far] > true[far] - 0.1)
    # With explicit bounds the bound is the points' box as well.
    g = DistanceField.from_points(pts, 0.02, bounds=((0.4, -0.1, -0.05), (0.6, 0.1, 0.15)))
    assert np.all(g(q) <= true + g.resolution) and g(np.array([[2.5, 0.0, 0.05]]))[0] > 1.9


def test_box_spheres_cover_the_box_tightly():
    rng = np.random.default_rng(2)
    X = RigidTransform(RotationMatrix(RollPitchYaw(0.3, -0.7, 1.1)), [0.1, -0.2, 0.3])
    half = np.array([0.14, 0.1675, 0.2335])  # TIAGo's torso lift box
    S = box_spheres(X, half, 0.06)
    c, r = np.array([s[0] for s in S]), np.array([s[1] for s in S])
    p_G = rng.uniform(-half, half, (5000, 3))
    p_B = p_G @ X.rotation().matrix().T + X.translation()
    covered = (np.linalg.norm(p_B[:, None] - c[None], axis=2) <= r[None] + 1e-12).any(axis=1)
    assert covered.all()
    # A sphere reaches at most its cell's half diagonal beyond the box (one bounding sphere: 0.32 m).
    assert r.max() < 0.1 < np.linalg.norm(half)
    # A small box is its own bounding sphere (the Panda's finger pads).
    (only,) = box_spheres(X, np.array([0.004, 0.0075, 0.0045]), 0.06)
    np.testing.assert_array_equal(only[0], X.translation())
    assert only[1] == float(np.linalg.norm([0.004, 0.0075, 0.0045]))


def test_tiago_spheres_cover_its_collision_boxes_at_random_configurations(tiago):
    from h2a_drake.planning.collision_world import robot_primitives

    empty, _, kin, spheres = tiago
    prims = robot_primitives(empty)
    # But for the base's own capsule (r 0.25 m, below the table top) no sphere is larger than 10 cm.
    assert spheres.r[spheres.r < 0.2].max() < 0.1 and len(spheres.r) < 200
    rng = np.random.default_rng(3)
    lo, hi = empty.joint_limits()
    Q = rng.uniform(np.maximum(lo, -1.5), np.minimum(hi, 1.5), (3, 11))
    plant = empty.plant
    for q in Q:
        ctx = empty.checker.UpdatePositions(empty.full_q(q))
        c = spheres.centres(kin.link_poses(q[None]))[0]
        for j, X_BG, e in zip(prims.box_body, prims.box_X_B, prims.box_half):
            body = prims.bodies[j]
            if kin.body_link[body.name()] in (0, 1, 2):
                continue
            X_WG = plant.EvalBodyPoseInWorld(ctx, body).multiply(X_BG)
            p = rng.uniform(-e, e, (200, 3)) @ X_WG.rotation().matrix().T + X_WG.translation()
            inside = (np.linalg.norm(p[:, None] - c[None], axis=2) <= spheres.r[None] + 1e-9).any(axis=1)
            assert inside.all(), body.name()


def test_tiago_at_home_is_far_from_the_scene_and_the_connection_term_sees_it(tiago, scene):
    empty, world, kin, spheres = tiago
    table, objects = scene
    clearance = SceneClearance(table, objects)
    # Home, 1 m behind the table: every sphere clears the table and both objects by > 0.5 m (the torso's
    # 0.32 m bounding sphere read -0.12 m against the object fields' constant 0.2 m outside their grids).
    assert _clearance(kin, spheres, clearance, Q_HOME)[0] > 0.5
    assert world.collision_free(Q_HOME)
    # The base driven up to the table, the arm still folded: the spheres and Drake agree where the folded
    # hand (in front of the base) reaches the table's edge (base x 0.75: free; 0.8: hand in the table).
    q_edge = Q_HOME.copy()
    q_edge[0] = 0.7
    assert world.collision_free(q_edge)
    assert _clearance(kin, spheres, clearance, q_edge)[0] > 0.0
    q_in = Q_HOME.copy()
    q_in[0] = 0.85
    assert world.env_collision(q_in) and _clearance(kin, spheres, clearance, q_in)[0] < 0.0
    # So a straight connection between them is free at every sample (the connection term's 0, not 0.5).
    s = np.linspace(0.0, 1.0, 12)[:, None]
    assert np.all(_clearance(kin, spheres, clearance, Q_HOME + s * (q_edge - Q_HOME)) > 0.0)


def test_tiago_arm_pushed_into_the_table_is_a_collision_for_the_spheres_and_drake(tiago, scene):
    empty, world, kin, spheres = tiago
    table, objects = scene
    clearance = SceneClearance(table, objects)
    R_down = RotationMatrix(RollPitchYaw(np.pi, 0.0, 0.0)).matrix()
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R_down, [0.3, -0.1, 0.15]
    # The base held 0.3 m behind the table's edge; the torso and arm reach down to the table top.
    locked = np.array([1e9, 1e9, 1e9, 5.0] + [1.0] * 7)
    q0 = Q_HOME.copy()
    q0[0] = 0.6
    q_above, r = ik_dls(kin, X[None], q0[None], iterations=300, joint_weights=locked)
    assert r[0] < 1e-3
    X[2, 3] = -0.01  # the TCP 1 cm into the table top, the fingertips further
    q_in, r = ik_dls(kin, X[None], q_above, iterations=300, joint_weights=locked)
    assert r[0] < 1e-3
    assert world.collision_free(q_above[0]) and _clearance(kin, spheres, clearance, q_above[0])[0] > 0.05
    assert world.env_collision(q_in[0]) and _clearance(kin, spheres, clearance, q_in[0])[0] < -0.02
