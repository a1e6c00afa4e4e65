"""Alg. 1–2 fitting (Kabsch, RANSAC, smoothing, trimming), fit_tracks and the fit-tracks CLI, on SYNTHETIC tracks."""

from __future__ import annotations

import numpy as np
import pytest

from h2a_drake.cli import main
from h2a_drake.errors import H2AError
from h2a_drake.video.fitting import (
    FitParams,
    _cost,
    _frame_stats,
    duplicate_track_weights,
    fit_tracks,
    object_frame_from_points,
    ransac_inliers,
    smooth_trajectory,
    tool_in_target,
    interaction_end,
    trim_to_interaction,
)
from h2a_drake.video.geometry import (
    apply_transforms,
    invert_transforms,
    kabsch_batch,
    make_transforms,
    pose_errors,
    so3_exp,
)
from h2a_drake.video.synthetic import make_synthetic_tracks


def _rigid(rng, B):
    return so3_exp(rng.normal(size=(B, 3))), rng.normal(size=(B, 3))


def test_kabsch_exact_on_noiseless_data_with_masked_garbage():
    rng = np.random.default_rng(0)
    B, M = 6, 20
    R, t = _rigid(rng, B)
    P = rng.normal(size=(B, M, 3))
    Q = np.einsum("bij,bmj->bmi", R, P) + t[:, None]
    w = rng.random((B, M)) > 0.3
    w[:, :3] = True
    Q = np.where(w[..., None], Q, np.nan)  # masked entries carry garbage
    R_est, t_est = kabsch_batch(P, Q, w)
    np.testing.assert_allclose(R_est, R, atol=1e-10)
    np.testing.assert_allclose(t_est, t, atol=1e-10)
    np.testing.assert_allclose(np.linalg.det(R_est), 1.0, atol=1e-12)


def test_kabsch_returns_proper_rotation_for_reflected_data():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(4, 30, 3))
    Q = P * np.array([1.0, 1.0, -1.0])  # a reflection: the unconstrained optimum has det -1
    R, _ = kabsch_batch(P, Q)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-12)


def test_kabsch_weights_match_point_repetition():
    rng = np.random.default_rng(2)
    P = rng.normal(size=(10, 3))
    Q = P @ so3_exp(np.array([0.3, -0.2, 0.1])).T + rng.normal(scale=0.1, size=(10, 3))
    w = np.array([1, 2, 1, 3, 1, 1, 2, 1, 1, 1.0])
    R_w, t_w = kabsch_batch(P, Q, w)
    rep = np.repeat(np.arange(10), w.astype(int))
    R_r, t_r = kabsch_batch(P[rep], Q[rep])
    np.testing.assert_allclose(R_w, R_r, atol=1e-12)
    np.testing.assert_allclose(t_w, t_r, atol=1e-12)


def test_ransac_rejects_40_percent_outliers():
    rng = np.random.default_rng(3)
    F, M = 20, 100
    R, t = _rigid(rng, F)
    P0 = rng.uniform(-0.05, 0.05, size=(M, 3))
    Pt = np.einsum("fij,mj->fmi", R, P0) + t[:, None] + rng.normal(scale=0.001, size=(F, M, 3))
    out = rng.random((F, M)) < 0.4
    Pt[out] += rng.uniform(-0.2, 0.2, size=(out.sum(), 3)) + 0.05 * np.sign(rng.normal(size=(out.sum(), 3)))
    valid = rng.random((F, M)) > 0.1
    res = ransac_inliers(P0, Pt, valid, n_iter=64, batch_size=3, threshold=0.01, rng=0)
    assert not np.any(res.inliers & out), "a gross outlier was kept"
    good = valid & ~out
    assert (res.inliers & good).sum() / good.sum() > 0.98
    assert not np.any(res.inliers & ~valid)
    rot, trans = pose_errors(make_transforms(res.R, res.t), make_transforms(R, t), P0.mean(0))
    assert rot.max() < 0.5 and trans.max() < 0.001
    plain = kabsch_batch(np.broadcast_to(P0, (F, M, 3)), Pt, valid.astype(float))  # no RANSAC: ruined
    rot_plain, _ = pose_errors(make_transforms(*plain), make_transforms(R, t))
    assert np.median(rot_plain) > 5 * np.median(rot)


def test_ransac_is_deterministic_for_a_seed():
    s = make_synthetic_tracks(H=30, M=64, seed=4)
    P = apply_transforms(s.X_WC, np.nan_to_num(s.points))
    a = ransac_inliers(P[0], P, s.visible & s.visible[0], rng=7)
    b = ransac_inliers(P[0], P, s.visible & s.visible[0], rng=7)
    np.testing.assert_array_equal(a.inliers, b.inliers)


def test_ransac_names_frame_with_too_few_tracks():
    P0 = np.zeros((5, 3))
    valid = np.ones((4, 5), bool)
    valid[2, 2:] = False
    with pytest.raises(H2AError, match="frame 2"):
        ransac_inliers(P0, np.zeros((4, 5, 3)), valid)


def _jitter(X):
    """Mean norm of second differences: translation (m) and rotation vector (rad)."""
    from h2a_drake.video.geometry import so3_log

    tr = X[:, :3, 3]
    rv = so3_log(X[:, :3, :3])
    return np.linalg.norm(np.diff(tr, 2, axis=0), axis=-1).mean(), np.linalg.norm(np.diff(rv, 2, axis=0), axis=-1).mean()


@pytest.mark.parametrize("seed", [0, 1])
def test_smoothing_reduces_jitter_and_never_worsens_error(seed):
    s = make_synthetic_tracks(H=150, M=128, noise_m=0.003, seed=seed)
    fit = fit_tracks(s.points, s.visible, s.X_WC)
    c = s.tool_W0[~s.is_outlier].mean(0)
    rot_raw, tr_raw = pose_errors(fit.X_W_raw, s.X_W_true, c)
    rot_s, tr_s = pose_errors(fit.X_W_smooth, s.X_W_true, c)
    assert np.median(rot_s) <= np.median(rot_raw) and np.median(tr_s) <= np.median(tr_raw)
    assert rot_s.mean() <= rot_raw.mean() and tr_s.mean() <= tr_raw.mean()
    j_raw, j_s = _jitter(fit.X_W_raw), _jitter(fit.X_W_smooth)
    assert j_s[0] < 0.7 * j_raw[0] and j_s[1] < 0.7 * j_raw[1]


def _smoothing_problem(seed=5, H=40, M=30):
    rng = np.random.default_rng(seed)
    P0 = rng.uniform(-0.05, 0.05, size=(M, 3)) + [0.2, 0.1, 0.7]
    R = so3_exp(np.cumsum(rng.normal(scale=0.05, size=(H, 3)), 0))
    t = np.cumsum(rng.normal(scale=0.01, size=(H, 3)), 0)
    P = np.einsum("hij,mj->hmi", R, P0) + t[:, None] + rng.normal(scale=0.004, size=(H, M, 3))
    w = (rng.random((H, M)) > 0.2).astype(float)
    return P0, P, w


def test_smoothing_with_zero_lambdas_is_per_frame_kabsch():
    P0, P, w = _smoothing_problem()
    R0, t0 = kabsch_batch(np.broadcast_to(P0, P.shape), P, w)
    R_init = so3_exp(np.random.default_rng(0).normal(scale=0.05, size=(len(P), 3))) @ R0  # perturbed start
    R, t = smooth_trajectory(P0, P, w, R_init, t0 + 0.01, 0.0, 0.0)
    np.testing.assert_allclose(R, R0, atol=1e-8)
    np.testing.assert_allclose(t, t0, atol=1e-8)


def test_smoothing_reaches_a_minimum_of_the_objective():
    P0, P, w = _smoothing_problem()
    R0, t0 = kabsch_batch(np.broadcast_to(P0, P.shape), P, w)
    lr, lt = 2.0, 3.0
    R, t = smooth_trajectory(P0, P, w, R0, t0, lr, lt)
    pivot = np.einsum("hm,mi->i", w, P0) / w.sum()
    q = np.where(w[..., None] > 0, P0 - pivot, 0.0)
    st, _, s2 = _frame_stats(q, P, w)
    c = t + R @ pivot
    f0 = _cost(st, R, c, lr * s2, lt)
    assert f0 < _cost(st, R0, t0 + R0 @ pivot, lr * s2, lt)
    rng = np.random.default_rng(1)
    for _ in range(10):  # random small perturbations on the manifold never decrease the cost
        d = rng.normal(scale=1e-4, size=(len(P), 6))
        assert _cost(st, so3_exp(d[:, :3]) @ R, c + d[:, 3:], lr * s2, lt) >= f0 - 1e-15


def test_fit_tracks_semantics_noiseless_with_occlusion_at_frame_0():
    s = make_synthetic_tracks(H=40, M=60, noise_m=0.0, outlier_frac=0.0, occlusion_frac=0.3, seed=6)
    assert not s.visible[0].all()
    fit = fit_tracks(s.points, s.visible, s.X_WC, FitParams(lambda_r=0.0, lambda_t=0.0))
    np.testing.assert_allclose(fit.X_W_raw[0], np.eye(4), atol=1e-12)
    for X in (fit.X_W_raw, fit.X_W_smooth):
        np.testing.assert_allclose(X, s.X_W_true, atol=1e-9)
    # tracks hidden in frame 0 get their true frame-0 positions as canonical points
    np.testing.assert_allclose(fit.canonical, s.tool_W0, atol=1e-9)
    np.testing.assert_array_equal(fit.inliers[1:], s.visible[1:])


def test_fit_tracks_handles_tracks_that_appear_later():
    """Frame 0 sees tracks 0-9 only; later frames see only re-seeded tracks 5-29 (no track seen throughout)."""
    s = make_synthetic_tracks(H=30, M=30, noise_m=0.0, outlier_frac=0.0, occlusion_frac=0.0, seed=7)
    vis = np.zeros((30, 30), bool)
    vis[0, :10] = True
    vis[1:10, 5:20] = True
    vis[10:, 15:30] = True
    pts = np.where(vis[..., None], s.points, np.nan)
    fit = fit_tracks(pts, vis, s.X_WC, FitParams(lambda_r=0.0, lambda_t=0.0))
    np.testing.assert_allclose(fit.X_W_raw, s.X_W_true, atol=1e-9)


def test_fit_tracks_is_fast_enough_for_small_inputs():
    s = make_synthetic_tracks(H=100, M=256, seed=8)
    import time

    t0 = time.perf_counter()
    fit_tracks(s.points, s.visible, s.X_WC)
    assert time.perf_counter() - t0 < 2.0  # the benchmark checks >= 500 frames/s properly


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda p, v, X: (p[..., :2], v, X), r"points must have shape \(H, M, 3\)"),
        (lambda p, v, X: (p, v[:, :-1], X), "visible must have shape"),
        (lambda p, v, X: (p, v, X[:3]), r"X_WC must have shape \(4, 4\)"),
        (lambda p, v, X: (p, v, X * np.array([[1, 1, -1, 1]] * 4)), "X_WC is not a rigid transform"),
    ],
)
def test_fit_tracks_bad_shapes(mutate, match):
    s = make_synthetic_tracks(H=10, M=20, seed=9)
    with pytest.raises(H2AError, match=match):
        fit_tracks(*mutate(s.points, s.visible, s.X_WC))


def test_fit_tracks_names_frame_with_fewer_than_3_visible_tracks():
    s = make_synthetic_tracks(H=10, M=20, seed=10)
    vis = s.visible.copy()
    vis[6] = False
    vis[6, :2] = True
    with pytest.raises(H2AError, match=r"frame 6: only 2 visible tracks"):
        fit_tracks(s.points, vis, s.X_WC)


def test_fit_tracks_names_frame_with_nan_visible_point():
    s = make_synthetic_tracks(H=10, M=20, seed=11)
    pts = s.points.copy()
    m = int(np.flatnonzero(s.visible[4])[0])
    pts[4, m, 1] = np.nan
    with pytest.raises(H2AError, match=rf"frame 4: visible track {m} has a non-finite point"):
        fit_tracks(pts, s.visible, s.X_WC)


def test_duplicate_tracks_are_down_weighted():
    s = make_synthetic_tracks(H=10, M=12, seed=12, occlusion_frac=0.0)
    pts = np.concatenate([s.points, s.points[:, [3, 3, 5]]], axis=1)
    vis = np.concatenate([s.visible, s.visible[:, [3, 3, 5]]], axis=1)
    w = duplicate_track_weights(pts, vis)
    expect = np.ones(15)
    expect[[3, 12, 13]] = 1 / 3
    expect[[5, 14]] = 1 / 2
    np.testing.assert_allclose(w, expect)


def test_trim_to_interaction_keeps_frames_from_first_within_threshold():
    H = 50
    x = np.linspace(0.5, 0.0, H)  # tool origin approaches the final pose linearly
    X = make_transforms(np.broadcast_to(np.eye(3), (H, 3, 3)), np.stack([x, 0 * x, 0 * x], -1))
    X[:5, 0, 3] = 0.01  # an early pass near the final pose also counts: "first frame within"
    kept, start = trim_to_interaction(X, 0.02)
    assert start == 0
    X[:5, 0, 3] = 0.5
    kept, start = trim_to_interaction(X, 0.15)
    assert start == int(np.argmax(x <= 0.15)) and len(kept) == H - start
    # measured at a tool point: rotating about the origin moves p_A = (0.2, 0, 0)
    Xr = make_transforms(so3_exp(np.outer(np.linspace(1.0, 0.0, H), [0, 0, 1])), np.zeros((H, 3)))
    assert trim_to_interaction(Xr, 0.1)[1] == 0
    assert trim_to_interaction(Xr, 0.1, p_A=np.array([0.2, 0, 0]))[1] > 0
    with pytest.raises(H2AError):
        trim_to_interaction(X, 0.0)


def test_interaction_end_cuts_a_retreat_after_a_held_pose():
    """Approach 0..39, tilt 40..69, hold 70..89, then un-tilt and withdraw 90..119 (a pour demo's shape)."""
    H = 120
    s = np.clip((np.arange(H) - 40) / 30.0, 0, 1) - np.clip((np.arange(H) - 90) / 30.0, 0, 1)
    x = np.concatenate([np.linspace(0.4, 0.0, 40), np.zeros(50), np.linspace(0.0, 0.3, 30)])
    X = make_transforms(so3_exp(np.outer(s * np.radians(110), [1, 0, 0])), np.stack([x, 0 * x, 0 * x], -1))
    end = interaction_end(X, still_frames=9)
    assert 89 <= end <= 91
    kept, start = trim_to_interaction(X, 0.18, end=end)
    assert start == int(np.argmax(x <= 0.18)) and len(kept) == end + 1 - start
    np.testing.assert_allclose(kept[-1], X[end])
    # a window longer than any still stretch, or one frame, keeps the last frame (Alg. 2 as written)
    assert interaction_end(X, still_frames=60) == H - 1
    assert interaction_end(X, still_frames=1) == H - 1
    # a recording that ends still: the last frame
    assert interaction_end(X[:85], still_frames=9) == 84
    with pytest.raises(H2AError):
        trim_to_interaction(X, 0.18, end=H)



def test_tool_in_target_composes_frames():
    rng = np.random.default_rng(13)
    target = rng.normal(size=(50, 3)) + [1.0, 0, 0]
    X_WB = object_frame_from_points(target)  # support: the centroid's x, y and the cloud's bottom
    np.testing.assert_allclose(X_WB[:2, 3], target.mean(0)[:2])
    assert X_WB[2, 3] == np.quantile(target[:, 2], 0.02) and X_WB[2, 3] < target[:, 2].mean() - 1.0
    np.testing.assert_allclose(object_frame_from_points(target, "centroid")[:3, 3], target.mean(0))
    np.testing.assert_allclose(X_WB[:3, :3], np.eye(3))
    X_WA0 = make_transforms(np.eye(3), np.array([0.2, 0.3, 0.4]))
    motion = make_transforms(*_rigid(rng, 5))
    X_BA = tool_in_target(motion, X_WA0, X_WB)
    np.testing.assert_allclose(X_WB @ X_BA, motion @ X_WA0, atol=1e-12)
    np.testing.assert_allclose(invert_transforms(X_BA) @ X_BA, np.broadcast_to(np.eye(4), (5, 4, 4)), atol=1e-12)


# ---------------------------------------------------------------------------------------------- CLI


def _write_tracks(path, **over):
    s = make_synthetic_tracks(H=120, M=128, seed=14)
    data = dict(points=s.points, visible=s.visible, X_WC=s.X_WC)
    data.update(over)
    np.savez(path, **{k: v for k, v in data.items() if v is not None})
    return s


def test_cli_round_trip(tmp_path, capsys):
    s = _write_tracks(tmp_path / "tracks.npz")
    out, png = tmp_path / "o" / "traj.npz", tmp_path / "o" / "fit.png"
    rc = main(["fit-tracks", str(tmp_path / "tracks.npz"), "--out", str(out), "--plot", str(png),
               "--lambda-r", "2", "--lambda-t", "0.5", "--threshold", "0.015"])
    assert rc == 0
    with np.load(out) as z:
        assert {"X_W_raw", "X_W_smooth", "inliers"} <= set(z.files)
        assert z["X_W_raw"].shape == z["X_W_smooth"].shape == (120, 4, 4)
        assert z["inliers"].shape == (120, 128) and z["inliers"].dtype == bool
        np.testing.assert_allclose(z["X_W_raw"][0], np.eye(4), atol=1e-12)
        ref = fit_tracks(s.points, s.visible, s.X_WC, FitParams(threshold=0.015, lambda_r=2, lambda_t=0.5))
        np.testing.assert_allclose(z["X_W_smooth"], ref.X_W_smooth)
        rot, tr = pose_errors(z["X_W_smooth"], s.X_W_true, s.tool_W0[~s.is_outlier].mean(0))
        assert np.median(rot) < 1.0 and np.median(tr) < 0.002
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in out.parent.iterdir()) == ["fit.png", "traj.npz"]  # no temp files left


def _run_bad(tmp_path, capsys, tracks):
    out = tmp_path / "out" / "traj.npz"
    rc = main(["fit-tracks", str(tracks), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc != 0
    assert len(err) == 1 and err[0].startswith("error: ")
    assert not out.exists() and not (out.parent.exists() and any(out.parent.iterdir()))
    return err[0]


def test_cli_missing_file(tmp_path, capsys):
    msg = _run_bad(tmp_path, capsys, tmp_path / "nope.npz")
    assert "nope.npz" in msg and "no such file" in msg


def test_cli_missing_key(tmp_path, capsys):
    _write_tracks(tmp_path / "t.npz", visible=None)
    msg = _run_bad(tmp_path, capsys, tmp_path / "t.npz")
    assert "t.npz" in msg and "visible" in msg


def test_cli_corrupt_npz(tmp_path, capsys):
    _write_tracks(tmp_path / "t.npz")
    data = (tmp_path / "t.npz").read_bytes()
    (tmp_path / "t.npz").write_bytes(data[: len(data) // 2])
    msg = _run_bad(tmp_path, capsys, tmp_path / "t.npz")
    assert "t.npz" in msg and "npz" in msg


def test_cli_too_few_visible_names_file_and_frame(tmp_path, capsys):
    s = make_synthetic_tracks(H=20, M=30, seed=15)
    vis = s.visible.copy()
    vis[11] = False
    _write_tracks(tmp_path / "t.npz", points=s.points, visible=vis, X_WC=s.X_WC)
    msg = _run_bad(tmp_path, capsys, tmp_path / "t.npz")
    assert "t.npz" in msg and "frame 11" in msg
