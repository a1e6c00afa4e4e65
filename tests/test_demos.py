"""SYNTHETIC demos: minimum-jerk motions, interactions, and a small rendered demo's files and labels."""

import json

import numpy as np
import pytest

from h2a_drake.assets.objects import object_info
from h2a_drake.video.demos import DemoParams, interpolate_keyframes, make_demos, min_jerk, motion_for
from h2a_drake.video.geometry import make_transforms, rotation_angle, so3_exp
from h2a_drake.video.recording import open_recording


def test_min_jerk_profile():
    t = np.linspace(0, 1, 101)
    s = min_jerk(t)
    assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) >= 0)
    v = np.gradient(s, t)
    assert abs(v[0]) < 1e-2 and abs(v[-1]) < 1e-2 and v.max() == pytest.approx(1.875, abs=0.01)


def test_keyframes_hit_and_pivot_moves_straight():
    A = np.eye(4)
    B = make_transforms(so3_exp(np.array([0.0, 1.5, 0.0])), [0.1, 0.0, 0.2])
    c = np.array([0.03, 0.0, 0.09])
    X, seg = interpolate_keyframes([A, B], np.array([1.0]), [c], 50)
    np.testing.assert_allclose(X[0], A, atol=1e-12)
    np.testing.assert_allclose(X[-1], B, atol=1e-9)
    p = X[:, :3, :3] @ c + X[:, :3, 3]  # the pivot's world path is the segment between its ends
    d = (p - p[0]) / np.linalg.norm(p[-1] - p[0])
    assert np.allclose(np.cross(d, d[-1]), 0, atol=1e-9)


@pytest.mark.parametrize("kind,tool,target", [("pour", "cup", "bowl"), ("hang", "mug", "mug_tree_3"),
                                              ("place", "cookie_box", "bowl")])
def test_interactions(kind, tool, target):
    rng = np.random.default_rng(3)
    X_WA = make_transforms(np.eye(3), [0.45, 0.2, 0.0])
    X_WB = make_transforms(np.eye(3), [0.55, -0.1, 0.0])
    m = motion_for(kind, object_info(tool), object_info(target), X_WA, X_WB, 150, rng)
    up = m.X_WA[:, :3, 2]
    tilt = np.degrees(np.arccos(np.clip(up[:, 2], -1, 1)))
    assert tilt[0] < 5
    end = m.X_WA[-1, :3, 3] - X_WB[:3, 3]
    if kind == "pour":
        assert 85 < tilt.max() < 135  # pour angle 90-130 deg plus tremor
        assert np.linalg.norm(end[:2]) < 0.2
    elif kind == "place":
        assert np.linalg.norm(end[:2]) < 0.02 and abs(end[2] - object_info(target).bottom_thickness) < 0.01
        assert np.ptp(m.X_WA[m.segments["retreat"]:, :3, 3], axis=0).max() < 1e-9  # released: still
    else:
        assert m.X_WA[-1, 2, 3] > 0.1  # hung on a branch, off the table
    # human-like: no jumps (max speed well below 2 m/s, smooth)
    v = np.linalg.norm(np.diff(m.X_WA[:, :3, 3], axis=0), axis=1) * 30
    assert v.max() < 2.0


@pytest.mark.parametrize("seed", range(6))
def test_a_demo_hangs_the_mug_with_the_branch_through_the_hole_clear_of_the_ring_and_body(seed):
    """Before session 7 the demos ended with the branch 6.5 mm inside the mug's wall, at the top of the ring."""
    from pydrake.math import RigidTransform

    from h2a_drake.solvers.privileged_hang_mug_tree import ring_gap
    from h2a_drake.tasks.hang_mug_tree import branch_threading

    mug, tree = object_info("mug"), object_info("mug_tree_3")
    X_WB = make_transforms(np.eye(3), [0.55, -0.1, 0.0])
    m = motion_for("hang", mug, tree, make_transforms(np.eye(3), [0.45, 0.2, 0.0]), X_WB, 150,
                   np.random.default_rng(seed))
    X_WM = m.X_WA[m.segments["settle"]]  # held, before it is lowered onto the branch and let go
    best = max((branch_threading(RigidTransform(X_WM), RigidTransform(X_WB), mug, tree, i)
                for i in range(len(tree.branches))), key=lambda t: t.threaded)
    assert best.threaded
    branch = tree.branches[best.branch]
    d_M = np.linalg.inv(X_WM[:3, :3]) @ X_WB[:3, :3] @ np.asarray(branch.direction)
    q = best.q_M
    assert 0.0005 < ring_gap(mug, q[0], q[2], d_M, branch.radius) < 0.0045  # just under the ring's top
    assert q[0] - branch.radius - mug.outer_radius > 0.004  # clear of the mug's body
    assert 0.5 * branch.length < best.s < 0.75 * branch.length


@pytest.fixture(scope="module")
def small_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    params = DemoParams(n_frames=12, width=320, height=240, focal=307.5)
    entries = make_demos("pour_in_bowl", ["S1"], 1, out, params, seed=4, show_progress=False)
    return out, entries[0]


def test_demo_files_are_labelled_synthetic(small_demo):
    out, e = small_demo
    assert e["recording"].startswith("synthetic_") and e["synthetic"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["synthetic"] and manifest["demos"][0]["recording"] == e["recording"]
    rec = open_recording(out / e["recording"])
    assert rec.synthetic and rec.metadata["task"] == "pour_in_bowl" and len(rec) == 12
    f = rec.frame(0)
    assert f.rgb.shape == (240, 320, 3) and (f.depth > 0).mean() > 0.5
    gt = np.load(out / e["ground_truth"])
    assert bool(gt["synthetic"]) and gt["X_WA"].shape == (12, 4, 4) and gt["X_BA"].shape == (12, 4, 4)
    np.testing.assert_allclose(np.linalg.inv(gt["X_WB"]) @ gt["X_WA"], gt["X_BA"], atol=1e-9)
    prompt = json.loads((out / e["prompt"]).read_text())
    x0, y0, x1, y1 = (int(v) for v in prompt["tool"].split(":")[1].split(","))
    assert 0 <= x0 < x1 < 320 and 0 <= y0 < y1 < 240
    # the tool box is where the tool is: its depth there is near the ground-truth distance to the camera
    p_C = np.linalg.inv(gt["X_WC"]) @ np.r_[gt["X_WA"][0, :3, 3] + [0, 0, 0.045], 1.0]
    d = f.depth[y0:y1, x0:x1]
    assert abs(np.median(d[d > 0]) - p_C[2]) < 0.06


def test_no_demo_shares_its_layout_with_the_trial_of_its_seed(small_demo):
    """Demo k and trial k had the same object layout before session 7 (a train/test leak)."""
    from h2a_drake.config import load_scenario
    from h2a_drake.paths import DIAGRAMS_DIR
    from h2a_drake.tasks import get_task
    from h2a_drake.video.demos import DEMO_LAYOUT_OFFSET

    out, e = small_demo
    gt = np.load(out / e["ground_truth"])
    assert int(gt["layout_seed"]) == e["seed"] + DEMO_LAYOUT_OFFSET == e["layout_seed"]
    scenario = load_scenario(DIAGRAMS_DIR / "pour_in_bowl.scenarios.yaml", "S1")
    task = get_task("pour_in_bowl")
    trial = task.sample_object_poses(scenario, e["seed"])["bowl"].GetAsMatrix4()
    demo = task.sample_object_poses(scenario, e["layout_seed"])["bowl"].GetAsMatrix4()
    np.testing.assert_allclose(gt["X_WB"], demo, atol=1e-12)
    assert np.linalg.norm(gt["X_WB"][:3, 3] - trial[:3, 3]) > 1e-3


def test_a_hang_demo_camera_sees_the_whole_mug_tree(tmp_path):
    """Before session 8 a demo camera had to see only the target's foot: tall trees were cut off."""
    from h2a_drake.video.demos import _project, target_extent_points

    params = DemoParams(n_frames=4, width=320, height=240, focal=307.5)
    e = make_demos("hang_mug_tree", ["S1"], 1, tmp_path, params, seed=0, show_progress=False)[0]
    gt = np.load(tmp_path / e["ground_truth"])
    corners = target_extent_points(object_info(e["target_model"]), gt["X_WB"])
    assert np.ptp(corners[:, 2]) > 0.35  # the tree's full height
    uv, z = _project(gt["K"], gt["X_WC"], corners)
    assert np.all(z > 0.2) and np.all((uv > 0) & (uv < [320, 240]))


def test_fitting_distance_fits_the_points_in_the_image():
    from h2a_drake.station import look_at
    from h2a_drake.video.demos import _project, fitting_distance

    K = np.array([[307.5, 0, 160], [0, 307.5, 120], [0, 0, 1.0]])
    pts = np.random.default_rng(0).uniform(-0.2, 0.2, (200, 3)) + [0.5, 0.0, 0.2]
    d = fitting_distance(K, 320, 240, pts, margin_px=10)
    c = pts.mean(0)
    for direction in ([1, 0, 0.5], [0, -1, 0.8], [-1, 1, 0.3]):
        u = np.asarray(direction, float) / np.linalg.norm(direction)
        uv, z = _project(K, look_at(c + d * u, c).GetAsMatrix4(), pts)
        assert np.all(z > 0) and np.all((uv > 10) & (uv < [310, 230]))
    # and no further than needed: at 70 % of it some point leaves the image
    uv, _ = _project(K, look_at(c + 0.7 * d * np.array([1, 0, 0.0]), c).GetAsMatrix4(), pts)
    assert not np.all((uv > 0) & (uv < [320, 240]))
