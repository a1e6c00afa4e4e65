"""The held tool's pose measured by ICP against a synthetic view, and the re-aim algebra."""

from __future__ import annotations

import numpy as np
import pytest

from h2a_drake.assets.objects import sample_points
from h2a_drake.planning.in_hand import (
    estimate_held_pose,
    expected_pose,
    hand_displacement,
    retarget,
    rotation_deg,
)
from h2a_drake.video.geometry import so3_exp


def pose(rotvec, p) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3] = so3_exp(np.asarray(rotvec, float)[None])[0]
    X[:3, 3] = p
    return X


def about(X_WO: np.ndarray, rotvec, p) -> np.ndarray:
    """``X_WO`` turned by ``rotvec`` (W axes) about the object's frame origin, then moved by ``p``."""
    D = pose(rotvec, p)
    D[:3, 3] += X_WO[:3, 3] - D[:3, :3] @ X_WO[:3, 3]
    return D @ X_WO


def visible_view(points_W: np.ndarray, eye: np.ndarray, rng, noise: float = 0.0005) -> np.ndarray:
    """A synthetic one-camera view (project-made, not rendered): the points on the side of the object that
    faces ``eye`` (within 0.01 m of the plane through the centroid), with Gaussian noise."""
    c = points_W.mean(axis=0)
    d = (eye - c) / np.linalg.norm(eye - c)
    P = points_W[(points_W - c) @ d > -0.01]
    return P + rng.normal(0.0, noise, P.shape)


@pytest.fixture(scope="module")
def mug():
    return sample_points("mug", 3000, seed=0), sample_points("mug", 20000, seed=1)


def test_icp_measures_a_mug_turned_8_degrees_and_moved_1_cm_in_the_hand(mug):
    model, dense = mug
    rng = np.random.default_rng(0)
    X_exp = pose([0.0, 0.0, 0.7], [0.55, -0.1, 0.3])
    X_true = about(X_exp, [0.0, np.radians(8.0), 0.0], [0.006, -0.004, 0.007])
    view = visible_view(dense @ X_true[:3, :3].T + X_true[:3, 3], np.array([1.4, 0.3, 0.8]), rng)
    # A finger beside the mug: a slab of points that the robot's spheres cover, filtered first.
    finger = rng.uniform([-0.01, -0.01, -0.02], [0.01, 0.01, 0.02], (400, 3)) + X_true[:3, 3] + [0.0, 0.05, 0.08]
    spheres = (np.array([X_true[:3, 3] + [0.0, 0.05, 0.08]]), np.array([0.035]))
    est = estimate_held_pose(np.vstack([view, finger]), model, X_exp, spheres)
    assert est.ok, est.reason
    assert np.linalg.norm(est.X_WO[:3, 3] - X_true[:3, 3]) < 0.0015
    assert rotation_deg(est.X_WO[:3, :3].T @ X_true[:3, :3]) < 1.0
    dp, dr = est.correction
    assert dp == pytest.approx(np.linalg.norm(X_true[:3, 3] - X_exp[:3, 3]), abs=0.0015)
    assert dr == pytest.approx(8.0, abs=1.0)
    js = est.to_json()
    assert js["ok"] and js["inlier_fraction"] > 0.8 and 0.5 < js["correction_cm"] < 1.5


def test_a_held_tool_not_in_view_or_too_far_off_is_not_measured(mug):
    model, dense = mug
    rng = np.random.default_rng(1)
    X_exp = pose([0.0, 0.0, 0.0], [0.5, 0.0, 0.3])
    # Nothing near the expected pose (the mug still on the table 30 cm below).
    away = dense @ np.eye(3) + [0.5, 0.0, 0.0]
    est = estimate_held_pose(away, model, X_exp)
    assert not est.ok and "observed points" in est.reason and np.allclose(est.X_WO, X_exp)
    # A mug 2.5 cm and 40 degrees off: whatever ICP makes of it, the estimate is refused.
    X_far = about(X_exp, [0.0, np.radians(40.0), 0.0], [0.0, 0.025, 0.0])
    view = visible_view(dense @ X_far[:3, :3].T + X_far[:3, 3], np.array([1.4, 0.3, 0.8]), rng)
    est = estimate_held_pose(view, model, X_exp)
    assert not est.ok and np.allclose(est.X_WO, X_exp)
    with pytest.raises(Exception, match="finite expected pose"):
        estimate_held_pose(view, model, np.full((4, 4), np.nan))


def test_the_re_aimed_hand_puts_the_displaced_tool_where_the_plan_put_it():
    rng = np.random.default_rng(2)
    X_WE_grasp = pose(rng.normal(size=3), rng.normal(size=3))
    X_WO_seen = pose(rng.normal(size=3), rng.normal(size=3))
    X_WE_now = pose(rng.normal(size=3), rng.normal(size=3))
    X_exp = expected_pose(X_WO_seen, X_WE_grasp, X_WE_now)
    X_EO_plan = np.linalg.inv(X_WE_grasp) @ X_WO_seen
    assert np.allclose(X_exp, X_WE_now @ X_EO_plan)
    X_meas = pose(0.1 * rng.normal(size=3), 0.01 * rng.normal(size=3)) @ X_exp
    delta_E = hand_displacement(X_WE_now, X_meas, X_exp)
    X_EO_meas = delta_E @ X_EO_plan
    assert np.allclose(X_WE_now @ X_EO_meas, X_meas)
    X_WE_path = np.stack([pose(rng.normal(size=3), rng.normal(size=3)) for _ in range(5)])
    aimed = retarget(X_WE_path, delta_E)
    assert np.allclose(aimed @ X_EO_meas, X_WE_path @ X_EO_plan)


def test_a_turn_about_a_cups_axis_is_not_claimed():
    from h2a_drake.assets.objects import symmetry_axis
    from h2a_drake.planning.in_hand import without_twist

    assert np.allclose(symmetry_axis("cup"), [0, 0, 1]) and symmetry_axis("mug") is None
    assert symmetry_axis("cup_handle") is None and symmetry_axis("plate") is not None
    X_exp = pose([0.3, -0.2, 0.5], [0.5, 0.1, 0.3])
    tilt = pose([np.radians(6.0), 0.0, 0.0], [0.004, 0.0, 0.0])
    twist = pose([0.0, 0.0, np.radians(20.0)], [0.0, 0.0, 0.0])
    X = X_exp @ tilt @ twist  # displaced in O: tilted 6°, turned 20° about the cup's axis
    Y = without_twist(X, X_exp, [0, 0, 1])
    assert np.allclose(Y[:3, 3], X[:3, 3])
    assert np.allclose(Y[:3, :3] @ [0, 0, 1], X[:3, :3] @ [0, 0, 1])  # the axis stays where it was measured
    assert rotation_deg(X_exp[:3, :3].T @ Y[:3, :3]) == pytest.approx(6.0, abs=1e-6)
    # ICP on a cup turned about its axis only: the estimate claims no turn.
    model, dense = sample_points("cup", 3000, seed=0), sample_points("cup", 20000, seed=1)
    X_true = X_exp @ pose([0.0, 0.0, np.radians(15.0)], [0.0, 0.0, 0.0])
    view = visible_view(dense @ X_true[:3, :3].T + X_true[:3, 3], np.array([1.4, 0.3, 0.8]), np.random.default_rng(4))
    est = estimate_held_pose(view, model, X_exp, symmetry_axis_O=[0, 0, 1])
    assert est.ok and est.correction[1] < 0.5 and est.correction[0] < 0.0015


def test_a_bowl_swung_40_degrees_about_its_rim_pinch_is_found_from_the_swing_starts():
    from h2a_drake.planning.in_hand import InHandParams, swing_starts

    model, dense = sample_points("bowl_wide", 3000, seed=0), sample_points("bowl_wide", 20000, seed=1)
    rng = np.random.default_rng(2)
    X_exp = pose([0.0, 0.0, 0.0], [0.55, -0.2, 0.10])  # lifted, level, as the plan carries it
    # Pinched at the rim's top on the +x side (radius 10.5 cm, 5 cm up), the closing axis radial (x_W):
    # E's x axis is the rim's tangent (y_W), its y axis the closing axis.
    X_WE = np.eye(4)
    X_WE[:3, :3] = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    X_WE[:3, 3] = X_exp[:3, 3] + [0.105, 0.0, 0.05]
    turn = swing_starts(X_exp, X_WE, [40.0])[1] @ np.linalg.inv(X_exp)  # 40° about E's x, through the pinch
    X_true = turn @ X_exp
    X_true[:3, 3] += [0.002, 0.0, -0.003]  # and slipped a little at the pinch
    view = visible_view(dense @ X_true[:3, :3].T + X_true[:3, 3], np.array([1.4, 0.3, 0.8]), rng)
    swing = InHandParams(max_translation=None, max_rotation_deg=60.0,
                         swing_hypotheses_deg=(20.0, 40.0))
    est = estimate_held_pose(view, model, X_exp, params=swing, symmetry_axis_O=[0.0, 0.0, 1.0], X_W_pivot=X_WE)
    assert est.ok, est.reason
    assert rotation_deg(est.X_WO[:3, :3].T @ X_true[:3, :3]) < 2.0
    assert np.linalg.norm(est.X_WO[:3, 3] - X_true[:3, 3]) < 0.005
    # From the expected pose alone (the hang's estimate) the swing is not measured.
    plain = estimate_held_pose(view, model, X_exp, symmetry_axis_O=[0.0, 0.0, 1.0])
    assert not plain.ok or rotation_deg(plain.X_WO[:3, :3].T @ X_true[:3, :3]) > 10.0
    # A bowl that left the pinch (5 cm lower: the rim below the pads) is refused by the pinch's gap.
    X_gone = X_true.copy()
    X_gone[:3, 3] += [0.0, 0.0, -0.05]
    view = visible_view(dense @ X_gone[:3, :3].T + X_gone[:3, 3], np.array([1.4, 0.3, 0.8]), rng)
    gone = estimate_held_pose(view, model, X_exp, params=swing, symmetry_axis_O=[0.0, 0.0, 1.0], X_W_pivot=X_WE)
    assert not gone.ok and gone.lost and "not in the hand" in gone.reason and gone.to_json()["lost"]
    assert not est.lost


def test_the_swing_envelope_adds_the_tool_turned_further_about_the_swing_axis():
    from h2a_drake.planning.in_hand import swing_envelope

    P = np.array([[0.1, 0.0, 0.05], [0.0, 0.0, 0.1]])
    delta = pose([np.radians(20.0), 0.0, 0.0], [0.0, 0.0, 0.0])
    env = swing_envelope(P, delta, 10.0)
    assert env.shape == (4, 3)
    assert np.allclose(env[:2], P @ delta[:3, :3].T)
    assert np.allclose(env[2:], P @ pose([np.radians(30.0), 0.0, 0.0], [0, 0, 0])[:3, :3].T)
    assert swing_envelope(P, np.eye(4), 10.0).shape == (2, 3) and swing_envelope(P, delta, 0.0).shape == (2, 3)
