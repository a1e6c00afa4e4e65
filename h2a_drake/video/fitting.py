"""Object-centric trajectory fitting from 3D point tracks (paper appendix, Alg. 1 and Alg. 2).

Conventions
-----------
``points`` (H, M, 3) are tool tracks in the camera frame C, ``visible`` (H, M) says which entries carry
information (invisible entries are never read, they may hold NaN), ``X_WC`` (4, 4) is the camera's world
pose. The fitted ``X_W[t]`` (H, 4, 4) is the world-frame rigid motion that takes frame 0's tool points to
frame t's: ``p_W(t) ~= X_W[t] @ p_W(0)``, so ``X_W[0]`` is the identity (for the raw fit exactly).

Canonical geometry (Alg. 1 line 2): a track visible in frame 0 has its frame-0 world position as canonical
point. A track first seen later (occluded in frame 0, or re-seeded by a tracker) gets the canonical point
``X_W_raw[s]^-1 p_W(s)`` from the first frame ``s`` in which it is visible and whose raw pose is already
known; frames are then refitted with the grown canonical set. Exact duplicate tracks (same values in every
frame, as in some project-page data) are weighted 1/multiplicity in the fits so every physical point
counts once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import LinAlgError, solveh_banded

from h2a_drake.errors import H2AError
from h2a_drake.video.geometry import (
    apply_transforms,
    hat,
    invert_transforms,
    kabsch_batch,
    make_transforms,
    so3_exp,
    so3_left_jacobian_inverse,
    so3_log,
    vee,
)


@dataclass(frozen=True)
class FitParams:
    """Parameters of :func:`fit_tracks`.

    Attributes:
        threshold: RANSAC inlier threshold epsilon in metres (Alg. 2). Real RGB-D trackers have ~1 cm noise.
        n_iter: RANSAC hypotheses per frame (N_iter).
        sample_size: points per hypothesis (the paper's batch size B), >= 3.
        refine_iters: re-estimations after RANSAC (inliers recomputed from the inlier Kabsch fit).
        lambda_r: rotation smoothness, dimensionless (see :func:`smooth_trajectory`).
        lambda_t: translation smoothness, dimensionless (see :func:`smooth_trajectory`).
        max_smooth_iters: Levenberg–Marquardt iterations of the smoothing.
        adaptive_k, adaptive_quantile: after RANSAC, a frame's inlier threshold becomes
            max(threshold, adaptive_k * quantile of its residuals) (see :func:`refine_inliers`; 0 disables).
        seed: RANSAC random seed (fits are deterministic for a given seed).
        chunk_frames: frames per vectorised RANSAC chunk (bounds memory: chunk * n_iter * M doubles).
    """

    threshold: float = 0.02
    n_iter: int = 64
    sample_size: int = 3
    refine_iters: int = 2
    lambda_r: float = 1.0
    lambda_t: float = 0.3
    max_smooth_iters: int = 30
    adaptive_k: float = 7.0
    adaptive_quantile: float = 0.25
    seed: int = 0
    chunk_frames: int = 64


@dataclass(frozen=True)
class RansacResult:
    """Output of :func:`ransac_inliers` for F frames: inliers (F, M) bool, R (F, 3, 3), t (F, 3) with
    ``Pt ~= R @ P0 + t`` fitted on the inliers, and n_inliers (F,)."""

    inliers: np.ndarray
    R: np.ndarray
    t: np.ndarray
    n_inliers: np.ndarray


@dataclass(frozen=True)
class FitResult:
    """Output of :func:`fit_tracks`.

    Attributes:
        X_W_raw: (H, 4, 4) per-frame RANSAC + Kabsch motions (frame 0's world tool points -> frame t's).
        X_W_smooth: (H, 4, 4) the same after the temporal smoothing of Alg. 1.
        inliers: (H, M) bool, the correspondences used (frame 0: the visible canonical tracks).
        canonical: (M, 3) canonical world points (frame-0 geometry); NaN for tracks never fitted.
        pivot: (3,) world point at which translation smoothness is measured (canonical centroid).
    """

    X_W_raw: np.ndarray
    X_W_smooth: np.ndarray
    inliers: np.ndarray
    canonical: np.ndarray
    pivot: np.ndarray


# --------------------------------------------------------------------------------------------- RANSAC


def _sample_without_replacement(n: np.ndarray, k: int, shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """k distinct sorted indices in [0, n_f) for each frame f: n (F,), returns (F, *shape, k) int."""
    F = n.shape[0]
    nb = n.reshape((F,) + (1,) * len(shape))
    picks = np.zeros((F,) + shape + (0,), dtype=np.int64)
    for j in range(k):  # k is the tiny sample size, not a number of points
        idx = np.floor(rng.random((F,) + shape) * (nb - j)).astype(np.int64)
        for i in range(j):  # shift past the already chosen (sorted) indices
            idx += idx >= picks[..., i]
        picks = np.sort(np.concatenate([picks, idx[..., None]], axis=-1), axis=-1)
    return picks


def _residuals_sq(P0: np.ndarray, Pt: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Squared residuals |R_k p0_m + t_k - p_m|^2 for K hypotheses at once as one batched matmul.

    P0, Pt: (F, M, 3) (centred for accuracy); R (F, K, 3, 3); t (F, K, 3). Returns (F, K, M).
    Uses |Rp0 + t - p|^2 = |p0|^2 + |p|^2 + |t|^2 + 2 t.(R p0) - 2 p.(R p0) - 2 t.p.
    """
    F, M, _ = P0.shape
    K = R.shape[1]
    outer = np.einsum("fmi,fmj->fmij", Pt, P0).reshape(F, M, 9)  # p p0^T
    feats_m = np.concatenate([P0, Pt, outer], axis=-1)  # (F, M, 15)
    Rt_t = np.einsum("fkji,fkj->fki", R, t)  # R^T t: t.(R p0) = (R^T t).p0
    feats_k = np.concatenate([2.0 * Rt_t, -2.0 * t, -2.0 * R.reshape(F, K, 9)], axis=-1)  # (F, K, 15)
    e2 = feats_k @ np.swapaxes(feats_m, -1, -2)  # (F, K, M)
    e2 += (np.sum(P0**2, -1) + np.sum(Pt**2, -1))[:, None, :]
    e2 += np.sum(t**2, -1)[:, :, None]
    return np.maximum(e2, 0.0)


def ransac_inliers(
    P0: np.ndarray,
    Pt: np.ndarray,
    valid: np.ndarray,
    n_iter: int = 64,
    batch_size: int = 3,
    threshold: float = 0.02,
    rng: np.random.Generator | int | None = None,
    weights: np.ndarray | None = None,
    refine_iters: int = 2,
    chunk_frames: int = 64,
    adaptive_k: float = 0.0,
    adaptive_quantile: float = 0.25,
) -> RansacResult:
    """RANSAC inlier selection with Kabsch (Alg. 2), vectorised over hypotheses and frames.

    For each frame, ``n_iter`` hypotheses are Kabsch fits of ``batch_size`` distinct valid correspondences;
    the one with most residuals below ``threshold`` wins (ties: the first). Its inlier set (plus its own
    sample, so there are always >= batch_size) is refitted by weighted Kabsch, then :func:`refine_inliers`
    recomputes the inliers from that fit and refits ``refine_iters`` times (``adaptive_k``/``_quantile``
    are passed to it; 0 keeps the fixed threshold of Alg. 2).

    Args:
        P0: (M, 3) or (F, M, 3) canonical points. Pt: (F, M, 3) points in each frame.
        valid: (F, M) bool, usable correspondences (invalid entries may hold NaN).
        rng: a Generator or a seed. weights: optional (M,) or (F, M) weights of the final fits.

    Returns:
        :class:`RansacResult` with inliers (F, M), R (F, 3, 3), t (F, 3): Pt ~= R P0 + t.

    Raises:
        H2AError: a frame has fewer than ``batch_size`` valid correspondences (names the frame index).
    """
    Pt = np.asarray(Pt, dtype=float)
    valid = np.asarray(valid, dtype=bool)
    F, M = valid.shape
    P0 = np.broadcast_to(np.asarray(P0, dtype=float), (F, M, 3))
    if batch_size < 3:
        raise ValueError("ransac_inliers: batch_size must be >= 3")
    rng = np.random.default_rng(rng)
    n_valid = valid.sum(axis=1)
    bad = np.flatnonzero(n_valid < batch_size)
    if bad.size:
        raise H2AError(f"frame {bad[0]}: only {n_valid[bad[0]]} usable tracks, RANSAC needs at least {batch_size}"
                       + (f" ({bad.size} such frames)" if bad.size > 1 else ""))
    w_final = np.ones((F, M)) if weights is None else np.broadcast_to(np.asarray(weights, float), (F, M))
    P0 = np.where(valid[..., None], P0, 0.0)
    Pt = np.where(valid[..., None], Pt, 0.0)
    thr2 = float(threshold) ** 2
    inliers = np.zeros((F, M), dtype=bool)
    order = np.argsort(~valid, axis=1, kind="stable")  # valid track indices first
    for s in range(0, F, chunk_frames):
        sl = slice(s, min(F, s + chunk_frames))
        f = sl.stop - sl.start
        v = valid[sl]
        # centre both sets (accuracy of the expanded residual); hypotheses live in centred coordinates
        cnt = n_valid[sl][:, None]
        A = P0[sl] - np.where(v[..., None], (P0[sl].sum(1) / cnt)[:, None], 0.0)
        A = np.where(v[..., None], A, 0.0)
        Bt = Pt[sl] - (Pt[sl].sum(1) / cnt)[:, None]
        Bt = np.where(v[..., None], Bt, 0.0)
        picks = _sample_without_replacement(n_valid[sl], batch_size, (n_iter,), rng)  # (f, K, B)
        idx = np.take_along_axis(order[sl][:, None, :], picks, axis=2)  # track ids (f, K, B)
        fi = np.arange(f)[:, None, None]
        R, t = kabsch_batch(A[fi, idx].reshape(-1, batch_size, 3), Bt[fi, idx].reshape(-1, batch_size, 3))
        e2 = _residuals_sq(A, Bt, R.reshape(f, n_iter, 3, 3), t.reshape(f, n_iter, 3))
        inl = (e2 < thr2) & v[:, None, :]
        best = np.argmax(inl.sum(-1), axis=1)
        chosen = inl[np.arange(f), best]
        np.put_along_axis(chosen, idx[np.arange(f), best], True, axis=1)
        inliers[sl] = chosen
    R, t = kabsch_batch(P0, Pt, inliers * w_final)
    return refine_inliers(P0, Pt, valid, R, t, threshold, inliers, w_final, refine_iters, adaptive_k,
                          adaptive_quantile)


def refine_inliers(P0: np.ndarray, Pt: np.ndarray, valid: np.ndarray, R: np.ndarray, t: np.ndarray,
                   threshold: float, inliers: np.ndarray, weights: np.ndarray | None = None,
                   iters: int = 2, adaptive_k: float = 0.0, adaptive_quantile: float = 0.25) -> RansacResult:
    """Re-estimation from a current fit, ``iters`` times: residuals of the valid tracks under (R, t)
    (F,3,3)/(F,3); per-frame threshold eps_f = max(threshold, adaptive_k * quantile_q(residuals_f));
    inliers = residuals < eps_f; weighted Kabsch refit. A frame keeps its previous inliers (F, M) when
    fewer than 3 would remain. P0 (M,3) or (F,M,3), Pt (F,M,3), valid (F,M).

    The adaptive part widens the threshold for trackers whose noise is larger than ``threshold`` (real
    RGB-D tracks have heavy-tailed cm-level errors); with a lower quantile it tolerates up to
    1 - adaptive_quantile outliers, and it never tightens below ``threshold``."""
    valid = np.asarray(valid, dtype=bool)
    F, M = valid.shape
    P0 = np.where(valid[..., None], np.broadcast_to(np.asarray(P0, float), (F, M, 3)), 0.0)
    Pt = np.where(valid[..., None], np.asarray(Pt, float), 0.0)
    w = np.ones((F, M)) if weights is None else np.broadcast_to(np.asarray(weights, float), (F, M))
    inliers = np.asarray(inliers, dtype=bool) & valid
    for _ in range(iters):
        pred = np.einsum("fij,fmj->fmi", R, P0) + t[:, None]
        e = np.linalg.norm(pred - Pt, axis=-1)
        thr = np.full(F, float(threshold))
        if adaptive_k > 0:
            q = np.nanquantile(np.where(valid, e, np.nan), adaptive_quantile, axis=1)
            thr = np.maximum(thr, adaptive_k * q)
        new = (e < thr[:, None]) & valid
        ok = new.sum(1) >= 3
        inliers = np.where(ok[:, None], new, inliers)
        R, t = kabsch_batch(P0, Pt, inliers * w)
    return RansacResult(inliers=inliers, R=R, t=t, n_inliers=inliers.sum(1))


# ------------------------------------------------------------------------------------------ smoothing


@dataclass(frozen=True)
class _FrameStats:
    """Sufficient statistics of the weighted data term per frame (all divided by the mean weight)."""

    W: np.ndarray  # (H,)
    qbar: np.ndarray  # (H, 3) weighted mean of canonical points minus pivot
    mu: np.ndarray  # (H, 3) weighted mean of observed points
    Cqq: np.ndarray  # (H, 3, 3)
    Cqp: np.ndarray  # (H, 3, 3)
    const: np.ndarray  # (H,) tr(Cqq) + sum w |p - mu|^2


def _frame_stats(q: np.ndarray, P: np.ndarray, w: np.ndarray) -> tuple[_FrameStats, float, float]:
    W = w.sum(1)
    Wsafe = np.where(W > 0, W, 1.0)
    qbar = np.einsum("hm,hmi->hi", w, q) / Wsafe[:, None]
    mu = np.einsum("hm,hmi->hi", w, P) / Wsafe[:, None]
    dq = q - qbar[:, None]
    dp = P - mu[:, None]
    Cqq = np.einsum("hm,hmi,hmj->hij", w, dq, dq)
    Cqp = np.einsum("hm,hmi,hmj->hij", w, dq, dp)
    cpp = np.einsum("hm,hmi,hmi->h", w, dp, dp)
    scale = W.mean() if W.mean() > 0 else 1.0
    # s^2: weighted mean squared distance of canonical points from the pivot (radius of gyration^2)
    s2 = float(np.einsum("hm,hmi,hmi->", w, q, q) / max(W.sum(), 1e-300))
    stats = _FrameStats(W / scale, qbar, mu, Cqq / scale, Cqp / scale, (np.trace(Cqq, axis1=1, axis2=2) + cpp) / scale)
    return stats, scale, max(s2, 1e-12)


def _cost(st: _FrameStats, R: np.ndarray, c: np.ndarray, kr: float, kt: float) -> float:
    data = st.const - 2.0 * np.einsum("hij,hji->h", R, st.Cqp)
    r = np.einsum("hij,hj->hi", R, st.qbar) + c - st.mu
    data = data + st.W * np.sum(r**2, -1)
    cost = float(np.sum(data))
    if R.shape[0] > 1:
        e = so3_log(R[1:] @ np.swapaxes(R[:-1], -1, -2))
        cost += kr * float(np.sum(e**2)) + kt * float(np.sum((c[1:] - c[:-1]) ** 2))
    return cost


def _normal_equations(st: _FrameStats, R: np.ndarray, c: np.ndarray, kr: float, kt: float):
    """Gauss–Newton blocks for the left perturbation R <- exp(d) R, c <- c + dc per frame.

    Returns D (H, 6, 6) diagonal blocks, O (H-1, 6, 6) blocks (row t, column t-1), g (H, 6)."""
    H = R.shape[0]
    D = np.zeros((H, 6, 6))
    g = np.zeros((H, 6))
    I3 = np.eye(3)
    # data, centred part: residuals R dq - dp
    Cr = R @ st.Cqq @ np.swapaxes(R, -1, -2)
    D[:, :3, :3] = np.trace(Cr, axis1=1, axis2=2)[:, None, None] * I3 - Cr
    N = R @ st.Cqp
    g[:, :3] = vee(N - np.swapaxes(N, -1, -2))
    # data, centroid part: sqrt(W) (R qbar + c - mu)
    u = np.einsum("hij,hj->hi", R, st.qbar)
    r = u + c - st.mu
    U = hat(u)
    W = st.W[:, None, None]
    D[:, :3, :3] += W * (np.sum(u**2, -1)[:, None, None] * I3 - u[:, :, None] * u[:, None, :])
    D[:, :3, 3:] += W * U
    D[:, 3:, :3] += -W * U
    D[:, 3:, 3:] += W * I3
    g[:, :3] += st.W[:, None] * np.cross(u, r)
    g[:, 3:] += st.W[:, None] * r
    O = np.zeros((max(H - 1, 0), 6, 6))
    if H > 1:
        e = so3_log(R[1:] @ np.swapaxes(R[:-1], -1, -2))  # (H-1, 3)
        Ja = so3_left_jacobian_inverse(e)  # d e / d delta_t
        Jb = -so3_left_jacobian_inverse(-e)  # d e / d delta_{t-1}  (= -Jr^-1(e))
        JaT = np.swapaxes(Ja, -1, -2)
        JbT = np.swapaxes(Jb, -1, -2)
        D[1:, :3, :3] += kr * JaT @ Ja
        D[:-1, :3, :3] += kr * JbT @ Jb
        O[:, :3, :3] = kr * JaT @ Jb
        g[1:, :3] += kr * np.einsum("hji,hj->hi", Ja, e)
        g[:-1, :3] += kr * np.einsum("hji,hj->hi", Jb, e)
        d = c[1:] - c[:-1]
        D[1:, 3:, 3:] += kt * I3
        D[:-1, 3:, 3:] += kt * I3
        O[:, 3:, 3:] = -kt * I3
        g[1:, 3:] += kt * d
        g[:-1, 3:] -= kt * d
    return D, O, g


_TRI_A, _TRI_B = np.tril_indices(6)
_FULL_A, _FULL_B = np.meshgrid(np.arange(6), np.arange(6), indexing="ij")


def _solve_block_tridiagonal(D: np.ndarray, O: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solves the symmetric positive definite block-tridiagonal system (6x6 blocks) as a banded matrix."""
    H = D.shape[0]
    n = 6 * H
    ab = np.zeros((12, n))
    t = np.arange(H)[:, None]
    ab[(_TRI_A - _TRI_B)[None, :], 6 * t + _TRI_B[None, :]] = D[:, _TRI_A, _TRI_B]
    if H > 1:
        a, b = _FULL_A.ravel(), _FULL_B.ravel()
        t1 = np.arange(1, H)[:, None]
        ab[(6 + a - b)[None, :], 6 * (t1 - 1) + b[None, :]] = O[:, a, b]
    return solveh_banded(ab, rhs.reshape(n), lower=True).reshape(H, 6)


def smooth_trajectory(
    P0: np.ndarray,
    P: np.ndarray,
    weights: np.ndarray,
    R_init: np.ndarray,
    t_init: np.ndarray,
    lambda_R: float,
    lambda_T: float,
    pivot: np.ndarray | None = None,
    max_iters: int = 30,
    tol: float = 1e-15,
) -> tuple[np.ndarray, np.ndarray]:
    """Temporal smoothing of Alg. 1: Levenberg–Marquardt on SO(3) x R^3 with a banded block-tridiagonal solve.

    Minimises over per-frame (R_t, t_t)::

        (1/Wbar) sum_t sum_m w_tm |R_t p0_m + t_t - p_tm|^2
          + lambda_R s^2 sum_t d_R(R_t, R_{t-1})^2 + lambda_T sum_t |c_t - c_{t-1}|^2

    with d_R the geodesic angle |log(R_t R_{t-1}^T)|, c_t = R_t pivot + t_t the image of the pivot (by
    default the weighted canonical centroid, so the translation term does not depend on where the world
    origin is), Wbar the mean over frames of sum_m w_tm and s^2 the weighted mean squared distance of the
    canonical points from the pivot. This is the paper's objective (with translations taken at the
    pivot) scaled by 1/Wbar, i.e. paper lambda_T = Wbar lambda_T and lambda_R = Wbar s^2 lambda_R: both
    lambdas here are dimensionless and independent of the number of tracks (~ smoothing window in frames^2).
    The data term is evaluated from per-frame sufficient statistics, so an iteration costs O(H).

    Args:
        P0: (M, 3) or (H, M, 3) canonical points. P: (H, M, 3) observations.
        weights: (H, M) >= 0; zero-weight entries are ignored (may hold NaN). Frames with no weight are
            interpolated by the smoothness terms (needs lambdas > 0).
        R_init: (H, 3, 3), t_init: (H, 3) initial motions (e.g. the raw RANSAC fits).
        pivot: (3,) point for the translation term.

    Returns:
        R (H, 3, 3), t (H, 3) with P_t ~= R_t P0 + t_t.
    """
    P = np.asarray(P, dtype=float)
    H, M, _ = P.shape
    w = np.asarray(weights, dtype=float)
    P0 = np.broadcast_to(np.asarray(P0, dtype=float), (H, M, 3))
    used = w > 0
    w = np.where(used, w, 0.0)
    P0 = np.where(used[..., None], P0, 0.0)
    P = np.where(used[..., None], P, 0.0)
    if pivot is None:
        pivot = np.einsum("hm,hmi->i", w, P0) / max(w.sum(), 1e-300)
    pivot = np.asarray(pivot, dtype=float)
    q = np.where(used[..., None], P0 - pivot, 0.0)
    st, _, s2 = _frame_stats(q, P, w)
    kr = float(lambda_R) * s2
    kt = float(lambda_T)
    R = np.asarray(R_init, dtype=float).copy()
    U, _, Vt = np.linalg.svd(R)  # project onto SO(3)
    R = U @ Vt
    c = np.asarray(t_init, dtype=float) + R @ pivot
    cost = _cost(st, R, c, kr, kt)
    mu = 1e-6
    for _ in range(max_iters):
        D, O, g = _normal_equations(st, R, c, kr, kt)
        diag = np.einsum("hii->hi", D)
        improved = False
        for _ in range(12):
            Dd = D + (mu * (diag + 1e-9))[..., None] * np.eye(6)
            try:
                x = _solve_block_tridiagonal(Dd, O, -g)
            except LinAlgError:
                mu *= 10.0
                continue
            R_new = so3_exp(x[:, :3]) @ R
            c_new = c + x[:, 3:]
            new_cost = _cost(st, R_new, c_new, kr, kt)
            if new_cost <= cost:
                improved = True
                break
            mu *= 10.0
        if not improved:
            break
        rel = (cost - new_cost) / max(cost, 1e-300)
        R, c, cost = R_new, c_new, new_cost
        mu = max(mu / 10.0, 1e-12)
        if rel < tol or np.max(np.abs(x)) < 1e-11:
            break
    return R, c - R @ pivot


# -------------------------------------------------------------------------------------------- fit_tracks


def _validate_tracks(points, visible, X_WC) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    points = np.asarray(points)
    visible = np.asarray(visible)
    X_WC = np.asarray(X_WC)
    if points.ndim != 3 or points.shape[-1] != 3 or points.shape[0] < 1 or points.shape[1] < 1:
        raise H2AError(f"points must have shape (H, M, 3), got {points.shape}")
    if not np.issubdtype(points.dtype, np.floating) and not np.issubdtype(points.dtype, np.integer):
        raise H2AError(f"points must be numeric, got dtype {points.dtype}")
    if visible.shape != points.shape[:2]:
        raise H2AError(f"visible must have shape {points.shape[:2]} (H, M) like points, got {visible.shape}")
    if visible.dtype != bool:
        if not np.all(np.isin(visible, (0, 1))):
            raise H2AError("visible must be boolean (or 0/1)")
        visible = visible.astype(bool)
    if X_WC.shape != (4, 4):
        raise H2AError(f"X_WC must have shape (4, 4), got {X_WC.shape}")
    X_WC = X_WC.astype(float)
    R = X_WC[:3, :3]
    if (not np.all(np.isfinite(X_WC)) or not np.allclose(X_WC[3], [0, 0, 0, 1], atol=1e-6)
            or not np.allclose(R.T @ R, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0):
        raise H2AError("X_WC is not a rigid transform (rotation must be orthonormal with det +1, last row 0 0 0 1)")
    points = points.astype(float)
    bad = visible & ~np.all(np.isfinite(points), axis=-1)
    if bad.any():
        f, m = np.argwhere(bad)[0]
        raise H2AError(f"frame {f}: visible track {m} has a non-finite point ({int(bad.sum())} such entries)")
    n = visible.sum(1)
    few = np.flatnonzero(n < 3)
    if few.size:
        raise H2AError(f"frame {few[0]}: only {n[few[0]]} visible tracks, at least 3 are needed"
                       + (f" ({few.size} such frames)" if few.size > 1 else ""))
    return points, visible, X_WC


def duplicate_track_weights(points: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(M,) weights 1/k for tracks that are exact copies of k-1 others in every frame (visibility included)."""
    key = np.where(visible[..., None], points, np.inf)  # (H, M, 3)
    rows = np.ascontiguousarray(np.swapaxes(key, 0, 1).reshape(points.shape[1], -1))
    _, inverse, counts = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
    return 1.0 / counts[inverse.ravel()]


def fit_tracks(points: np.ndarray, visible: np.ndarray, X_WC: np.ndarray, params: FitParams = FitParams()) -> FitResult:
    """Alg. 1: raw per-frame RANSAC + Kabsch motions, then temporal smoothing.

    Per frame: Alg. 2 RANSAC (fixed ``params.threshold``) on the tracks visible in that frame and with a
    known canonical point, a weighted Kabsch on its inliers, then ``refine_iters`` re-estimations whose
    threshold may widen to ``adaptive_k`` x the lower-quartile residual (a departure from Alg. 2's fixed
    epsilon, needed for the cm-level heavy-tailed noise of real trackers; ``adaptive_k=0`` restores it).
    The smoothing (:func:`smooth_trajectory`) weights each inlier by 1/duplicate-multiplicity, starting
    from the raw fits. Frame 0 is the identity in the raw fit; its inliers are its visible tracks.

    Args:
        points: (H, M, 3) tool tracks in the camera frame (metres).
        visible: (H, M) bool; invisible entries carry no information.
        X_WC: (4, 4) camera pose in the world.

    Returns:
        :class:`FitResult`; ``X_W_*[t]`` takes frame 0's world tool points to frame t's.

    Raises:
        H2AError: wrong shapes, non-finite visible points, or a frame with < 3 visible tracks (or with < 3
            tracks whose canonical position is known), naming the frame.
    """
    points, visible, X_WC = _validate_tracks(points, visible, X_WC)
    H, M, _ = points.shape
    rng = np.random.default_rng(params.seed)
    P = np.where(visible[..., None], points @ X_WC[:3, :3].T + X_WC[:3, 3], 0.0)
    dup_w = duplicate_track_weights(points, visible)

    known = visible[0].copy()
    canonical = np.where(known[:, None], P[0], 0.0)
    R_raw = np.tile(np.eye(3), (H, 1, 1))
    t_raw = np.zeros((H, 3))
    inliers = np.zeros((H, M), dtype=bool)
    inliers[0] = visible[0]
    fitted = np.zeros(H, dtype=bool)
    fitted[0] = True

    def fit(frames: np.ndarray) -> None:
        res = ransac_inliers(canonical, P[frames], visible[frames] & known, params.n_iter, params.sample_size,
                             params.threshold, rng, dup_w, params.refine_iters, params.chunk_frames,
                             params.adaptive_k, params.adaptive_quantile)
        R_raw[frames], t_raw[frames], inliers[frames] = res.R, res.t, res.inliers
        fitted[frames] = True

    grown = False
    while True:  # waves: fit what can be fitted, then give canonical points to newly seen tracks
        usable = (visible & known).sum(1)
        todo = np.flatnonzero(~fitted & (usable >= max(3, params.sample_size)))
        if todo.size:
            fit(todo)
        new = ~known & np.any(visible & fitted[:, None], axis=0)
        if not new.any():
            break
        first = np.argmax(visible & fitted[:, None], axis=0)  # (M,) first fitted frame seeing the track
        m = np.flatnonzero(new)
        s = first[m]
        Rs, ts = R_raw[s], t_raw[s]
        canonical[m] = np.einsum("mji,mj->mi", Rs, P[s, m] - ts)  # R^T (p - t)
        known[m] = True
        grown = True
    if not fitted.all():
        f = int(np.flatnonzero(~fitted)[0])
        raise H2AError(f"frame {f}: fewer than 3 of its visible tracks are seen in earlier frames "
                       f"({int((visible[f] & known).sum())}), so its motion cannot be related to frame 0")
    if grown and H > 1:  # refit every frame with the grown canonical set, starting from the raw fits
        f = np.arange(1, H)
        res = refine_inliers(canonical, P[f], visible[f] & known, R_raw[f], t_raw[f], params.threshold,
                             inliers[f], dup_w, max(1, params.refine_iters), params.adaptive_k,
                             params.adaptive_quantile)
        R_raw[f], t_raw[f], inliers[f] = res.R, res.t, res.inliers

    weights = inliers * dup_w
    R_s, t_s = smooth_trajectory(canonical, P, weights, R_raw, t_raw, params.lambda_r, params.lambda_t,
                                 max_iters=params.max_smooth_iters)
    pivot = np.einsum("hm,mi->i", weights, canonical) / weights.sum()
    canon_out = np.where(known[:, None], canonical, np.nan)
    return FitResult(make_transforms(R_raw, t_raw), make_transforms(R_s, t_s), inliers, canon_out, pivot)


# ------------------------------------------------------------------------------ target frame and trimming


#: The object-frame convention of the whole project (extraction, the priors' data, the prior sampler at test
#: time): ``support``. Priors record the convention of their data, and loading one of another is an error.
CLOUD_FRAME = "support"
CLOUD_FRAMES = ("support", "centroid")
SUPPORT_QUANTILE = 0.02  # the support height: this quantile of the points' heights (robust to a few strays)


def object_frame_from_points(points: np.ndarray, origin: str = CLOUD_FRAME) -> np.ndarray:
    """Pose (4, 4) of an object frame from its points (N, 3) (NaN rows ignored), axes parallel to the points'
    frame (the world: z up). ``origin``:

    - ``support`` (the project's convention): x, y of the centroid, z of the cloud's bottom (the
      ``SUPPORT_QUANTILE`` height), where the object stands on the table. The height of a centroid depends on
      how much of a tall object a camera sees: the mug tree's centroid sat 4 cm above its foot in the demo
      videos (the base disc dominates their views and the top of the post is outside some) and 15 cm above it
      in the robot's cameras, so a hang learned in one frame missed the branch by 5-7 cm in the other;
    - ``centroid``: the project-page convention for the tool frame A at frame 0 (the paper's data)."""
    points = np.asarray(points, dtype=float)
    ok = np.all(np.isfinite(points), axis=-1) if points.ndim == 2 else np.zeros(0, bool)
    if points.ndim != 2 or points.shape[-1] != 3 or ok.sum() == 0:
        raise H2AError(f"object points must be (N, 3) with at least one finite point, got {points.shape}")
    if origin not in CLOUD_FRAMES:
        raise H2AError(f"object frame origin must be one of {', '.join(CLOUD_FRAMES)}, got {origin!r}")
    p = points[ok].mean(0)
    if origin == "support":
        p[2] = np.quantile(points[ok, 2], SUPPORT_QUANTILE)
    return make_transforms(np.eye(3), p)


def tool_in_target(X_W_motion: np.ndarray, X_WA0: np.ndarray, X_WB: np.ndarray) -> np.ndarray:
    """X_BA(h) = X_WB^-1 X_W(h) X_WA0: the tool frame A in the target frame B per frame.

    X_W_motion: (H, 4, 4) fitted motions (frame 0 -> frame h); X_WA0: (4, 4) tool frame at frame 0;
    X_WB: (4, 4) static target pose, or (H, 4, 4) if the target moves. Returns (H, 4, 4)."""
    return invert_transforms(np.asarray(X_WB, float)) @ X_W_motion @ np.asarray(X_WA0, float)


def interaction_end(X_BA: np.ndarray, still_frames: int, pos_tol_m: float = 0.01, rot_tol_deg: float = 4.0) -> int:
    """The last frame of the last still window: ``still_frames`` consecutive frames over which the tool
    stays within ``pos_tol_m`` (origin of A) and ``rot_tol_deg`` of the window's last frame.

    A demonstrator who holds the final pose and then withdraws the tool (un-tilting a cup after pouring)
    ends the interaction at the end of the hold; what follows is a retreat, not part of the skill.
    ``still_frames <= 1`` or no still window: the last frame (Alg. 2 as written)."""
    X_BA = np.asarray(X_BA, dtype=float)
    H = X_BA.shape[0]
    w = int(still_frames)
    if w <= 1 or H < w:
        return H - 1
    p, R = X_BA[:, :3, 3], X_BA[:, :3, :3]
    win = np.lib.stride_tricks.sliding_window_view(np.arange(H), w)  # (H-w+1, w): window ending at win[:, -1]
    last = win[:, -1]
    dp = np.linalg.norm(p[win] - p[last][:, None], axis=-1).max(1)
    cos = (np.einsum("kwij,kij->kw", R[win], R[last]) - 1.0) / 2.0
    dang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))).max(1)
    still = (dp <= pos_tol_m) & (dang <= rot_tol_deg)
    return int(last[still][-1]) if still.any() else H - 1


def trim_to_interaction(X_BA: np.ndarray, threshold_m: float, p_A: np.ndarray | None = None,
                        end: int | None = None) -> tuple[np.ndarray, int]:
    """Keeps the interaction segment: frames from the first one whose tool point is within ``threshold_m``
    of its position in the final frame, up to and including the final frame.

    The distance is |X_BA[h] p_A - X_BA[end] p_A| (Euclidean, metres, in frame B), with ``p_A`` the tool
    point in frame A (default the origin of A, i.e. the tool centroid for frames from
    :func:`object_frame_from_points`). Rotation is not part of the distance. The paper uses 0.15–0.2 m.
    ``end`` is the final frame (default the last one; see :func:`interaction_end`).

    Returns:
        (X_BA[start:end + 1], start). The final frame always qualifies, so at least one frame is kept.
    """
    X_BA = np.asarray(X_BA, dtype=float)
    if X_BA.ndim != 3 or X_BA.shape[1:] != (4, 4) or X_BA.shape[0] < 1:
        raise H2AError(f"X_BA must have shape (H, 4, 4) with H >= 1, got {X_BA.shape}")
    if not threshold_m > 0:
        raise H2AError(f"trim threshold must be positive, got {threshold_m}")
    end = X_BA.shape[0] - 1 if end is None else int(end)
    if not 0 <= end < X_BA.shape[0]:
        raise H2AError(f"trim end frame {end} outside 0..{X_BA.shape[0] - 1}")
    p = np.zeros(3) if p_A is None else np.asarray(p_A, dtype=float)
    pos = apply_transforms(X_BA[: end + 1], p[None])[:, 0]
    d = np.linalg.norm(pos - pos[end], axis=-1)
    start = int(np.argmax(d <= threshold_m))
    return X_BA[start: end + 1], start
