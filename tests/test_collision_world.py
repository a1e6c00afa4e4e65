"""The point-cloud collision world (h2a_drake.planning.collision_world)."""

from __future__ import annotations

import numpy as np
import pytest

from h2a_drake.errors import H2AError
from h2a_drake.planning.collision_world import (
    CollisionWorldParams,
    brute_force_env_collision,
    build_collision_world,
    cloud_to_boxes,
    merge_cells,
    occupied_cells,
    robot_primitives,
    subtract_box,
)
from h2a_drake.planning.scenes import table_cloud, tabletop_cloud, wall_cloud
from h2a_drake.robots.panda import Q_HOME


def _cells_of_boxes(lo, hi):
    cells = []
    for a, b in zip(lo, hi):
        g = np.stack(np.meshgrid(*[np.arange(a[k], b[k]) for k in range(3)], indexing="ij"), -1).reshape(-1, 3)
        cells.append(g)
    return np.vstack(cells)


def test_merge_covers_exactly_the_occupied_cells_without_overlap():
    rng = np.random.default_rng(3)
    pts = np.vstack([rng.uniform(0, 0.2, (3000, 3)), rng.normal(0.5, 0.05, (2000, 3))])
    keys = occupied_cells(pts, 0.02)
    lo, hi = merge_cells(keys)
    assert len(lo) < len(keys)
    cells = _cells_of_boxes(lo, hi)
    assert len(cells) == len(keys)  # no cell covered twice
    assert {tuple(c) for c in cells} == {tuple(k) for k in keys}


def test_occupied_cells_lattice_and_min_points():
    pts = np.array([[0.001, 0.001, 0.001], [0.009, 0.002, 0.003], [0.011, 0.0, 0.0], [-0.001, 0.0, 0.0]])
    assert occupied_cells(pts, 0.01).tolist() == [[-1, 0, 0], [0, 0, 0], [1, 0, 0]]
    assert occupied_cells(pts, 0.01, min_points=2).tolist() == [[0, 0, 0]]
    with pytest.raises(H2AError):
        occupied_cells(np.zeros((3, 2)), 0.01)
    with pytest.raises(H2AError):
        occupied_cells(np.array([[np.nan, 0, 0]]), 0.01)


def test_table_plane_becomes_one_box_and_the_count_is_bounded():
    rng = np.random.default_rng(0)
    table = table_cloud(rng, 20000, base_clearance=0.0)
    lo, hi, res, _ = cloud_to_boxes(table, CollisionWorldParams(resolution=0.01))
    assert len(lo) == 1 and res == 0.01
    assert np.allclose(lo[0][:2], [-0.2, -0.7], atol=0.011) and np.allclose(hi[0][:2], [0.9, 0.7], atol=0.011)
    # A noisy wall at 1 cm needs thousands of boxes: the bound coarsens the resolution.
    wall = wall_cloud(rng, 25000, thickness_sd=0.005)
    lo, hi, res, _ = cloud_to_boxes(wall, CollisionWorldParams(resolution=0.01, max_boxes=300, table_fill_ratio=None))
    assert len(lo) <= 300 and res > 0.01


def test_table_box_is_one_layer_unless_the_table_straddles_two():
    rng = np.random.default_rng(4)
    table = table_cloud(rng, 20000, z=0.0005, noise_sd=0.0002, base_clearance=0.0)  # in layer 0
    feet = rng.uniform([0.4, -0.1, 0.002], [0.5, 0.1, 0.015], (2000, 3))  # an object's foot, up to 1.5 cm
    params = CollisionWorldParams(resolution=0.01, base_keep_out=None)
    lo, hi, _, _ = cloud_to_boxes(np.vstack([table, feet]), params)
    top = hi[np.argmax(np.prod(hi[:, :2] - lo[:, :2], axis=1)), 2]
    assert top == pytest.approx(0.01)  # the feet's upper layer stays the feet's boxes
    # The same table at z = 1 cm ± 2 mm fills layers 0 and 1: one box over both.
    straddling = table_cloud(rng, 20000, z=0.01, noise_sd=0.002, base_clearance=0.0)
    lo, hi, _, _ = cloud_to_boxes(straddling, params)
    assert len(lo) == 1 and lo[0][2] == pytest.approx(0.0) and hi[0][2] == pytest.approx(0.02)


def test_subtract_box_partitions_the_rest():
    parts = subtract_box(np.array([0, 0, 0]), np.array([10, 10, 2]), np.array([4, 4, -5]), np.array([6, 6, 1]))
    cells = _cells_of_boxes([p[0] for p in parts], [p[1] for p in parts])
    assert len(cells) == 200 - 4 * 1
    assert not np.any(np.all((cells >= [4, 4, 0]) & (cells < [6, 6, 1]), axis=1))


@pytest.fixture(scope="module")
def tabletop_world():
    rng = np.random.default_rng(1)
    return build_collision_world(tabletop_cloud(rng, 50000))


def test_tabletop_world_is_small_and_home_is_free(tabletop_world):
    w = tabletop_world
    assert w.num_boxes <= w.params.max_boxes and w.resolution == 0.01
    assert w.collision_free(Q_HOME)
    # Reaching down through the table is a collision with the cloud, named as such.
    q_down = np.array([0.0, 1.7, 0.0, -0.1, 0.0, 1.9, 0.785])  # TCP at z ≈ 3 mm, fingers into the table
    assert not w.collision_free(q_down)
    assert "with the cloud" in w.collision_report(q_down)


def test_drake_verdicts_match_the_brute_force_cell_check(tabletop_world):
    w = tabletop_world
    prims = robot_primitives(w)
    assert len(prims.cap_r) >= 10 and len(prims.box_half) == 8  # two fingers x 2 x 2 pad tiles
    rng = np.random.default_rng(7)
    lo, hi = w.joint_limits()
    Q = rng.uniform(lo, hi, (60, 7))
    drake = np.array([w.env_collision(q) for q in Q])
    brute = np.array([brute_force_env_collision(w, prims, q) for q in Q])
    assert 0.1 < drake.mean() < 0.9  # both verdicts occur
    assert np.array_equal(drake, brute)


def test_attached_tool_moves_with_the_hand_and_excluded_points_are_free():
    rng = np.random.default_rng(2)
    # A 20 cm rod held along the approach axis, 5–25 cm beyond the TCP.
    rod_E = np.c_[rng.normal(0, 0.005, 800), rng.normal(0, 0.005, 800), rng.uniform(0.05, 0.25, 800)]
    table = table_cloud(rng, 20000)
    q = np.array([0.0, 0.35, 0.0, -2.0, 0.0, 2.35, 0.785])  # hand pointing down, TCP ~0.28 m above the table
    bare = build_collision_world(table)
    held = build_collision_world(table, attached_points_E=rod_E)
    assert bare.collision_free(q) and not held.collision_free(q)
    assert held.collision_free(Q_HOME)
    # Excluding the table (intended contact) leaves the world empty.
    assert build_collision_world(table, exclude_points=[table]).num_boxes == 0


def test_bad_cloud_is_one_line_error():
    with pytest.raises(H2AError, match="N,3"):
        build_collision_world(np.zeros((4, 4)))
