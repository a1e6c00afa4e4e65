"""2D point tracking inside the tool mask and lifting to 3D with depth.

The seam is :class:`PointTracker`: ``track(grays (T,H,W) uint8, masks (T,H,W) bool) -> Tracks2D`` with
pixel positions ``uv`` (T, M, 2) and a visibility mask (T, M); a learned tracker (CoTracker-like) fits the
same signature. The default :class:`LucasKanadeTracker` seeds Shi–Tomasi corners inside the (eroded) first
mask, follows them with pyramidal Lucas–Kanade (``cv2.calcOpticalFlowPyrLK``), keeps a track only while
the forward–backward error is below ``fb_max_px`` and it stays inside the frame's mask, and re-seeds new
tracks (new columns) inside the mask, away from live ones, when fewer than ``reseed_fraction`` of
``max_tracks`` are alive. A track that died never comes back.

Before tracking, each frame is contrast-normalised locally (:func:`normalize_local_contrast`: minus the
Gaussian local mean, over the local standard deviation, scale ``normalize_sigma_px``). Brightness constancy
fails on a turning object, whose shading changes with its orientation to the light while its print moves
with the surface; LK then lags the motion a little at every frame, and the lag accumulates through every
re-seeding. On the project's synthetic pours the extracted final tilt was below the truth on all 48 demos
(median -4.5 deg, worst -26 deg); with the normalisation the median lag on the worst twelve fell to
-1.6 deg (measured against the demos' ground truth, which extraction never reads).

:func:`lift_tracks` turns the tracks into camera-frame 3D points with the depth image and the intrinsics;
a track is visible in 3D only where its pixel has depth and the 3x3 neighbourhood has no depth edge.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from h2a_drake.errors import H2AError


@dataclass(frozen=True)
class Tracks2D:
    """uv (T, M, 2) float pixels (x right, y down; NaN where not visible), visible (T, M) bool."""

    uv: np.ndarray
    visible: np.ndarray


class PointTracker(Protocol):
    def track(self, grays: np.ndarray, masks: np.ndarray) -> Tracks2D: ...


@dataclass(frozen=True)
class LKParams:
    max_tracks: int = 300
    reseed_fraction: float = 0.6
    quality: float = 0.005
    min_distance_px: int = 4
    block_size: int = 5
    win_px: int = 11  # small windows: a window overlapping the static background biases motion to zero
    levels: int = 3
    fb_max_px: float = 0.7
    mask_erode_px: int = 5  # tracks keep this far from the mask boundary (silhouette points slide)
    normalize_sigma_px: float = 3.0  # local contrast normalisation scale (0: track the raw grey images)


class LucasKanadeTracker:
    """Pyramidal LK with a forward–backward check and re-seeding (see the module docstring)."""

    def __init__(self, params: LKParams = LKParams()):
        self.p = params

    def _erode(self, mask: np.ndarray) -> np.ndarray:
        m = mask.astype(np.uint8)
        if self.p.mask_erode_px > 0:
            k = 2 * self.p.mask_erode_px + 1
            m = cv2.erode(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
        return m

    def _seed(self, gray: np.ndarray, m: np.ndarray, alive_uv: np.ndarray, n: int) -> np.ndarray:
        if len(alive_uv):
            xy = np.round(alive_uv).astype(np.int32)
            ok = (xy[:, 0] >= 0) & (xy[:, 1] >= 0) & (xy[:, 0] < m.shape[1]) & (xy[:, 1] < m.shape[0])
            blocked = np.zeros_like(m)
            blocked[xy[ok, 1], xy[ok, 0]] = 1
            blocked = cv2.dilate(blocked, np.ones((2 * self.p.min_distance_px + 1,) * 2, np.uint8))
            m = m & (1 - blocked)
        if n <= 0 or not m.any():
            return np.zeros((0, 2), np.float32)
        pts = cv2.goodFeaturesToTrack(gray, n, self.p.quality, self.p.min_distance_px, mask=m,
                                      blockSize=self.p.block_size)
        return np.zeros((0, 2), np.float32) if pts is None else pts.reshape(-1, 2).astype(np.float32)

    def track(self, grays: np.ndarray, masks: np.ndarray) -> Tracks2D:
        T, h, w = grays.shape
        if self.p.normalize_sigma_px > 0:
            grays = normalize_local_contrast(grays, self.p.normalize_sigma_px)
        lk = dict(winSize=(self.p.win_px, self.p.win_px), maxLevel=self.p.levels,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        cols: list[np.ndarray] = []  # per track: (T, 2) positions
        start = self._seed(grays[0], self._erode(masks[0]), np.zeros((0, 2)), self.p.max_tracks)
        uv = np.full((T, len(start), 2), np.nan, np.float32)
        uv[0] = start
        alive = np.ones(len(start), bool)
        blocks = [uv]
        for t in range(1, T):
            cur = np.concatenate(blocks, axis=1) if len(blocks) > 1 else blocks[0]
            blocks = [cur]
            idx = np.flatnonzero(alive)
            m_t = self._erode(masks[t])
            if idx.size:
                p0 = cur[t - 1, idx].reshape(-1, 1, 2)
                p1, st1, _ = cv2.calcOpticalFlowPyrLK(grays[t - 1], grays[t], p0, None, **lk)
                p0r, st2, _ = cv2.calcOpticalFlowPyrLK(grays[t], grays[t - 1], p1, None, **lk)
                p1 = p1.reshape(-1, 2)
                fb = np.linalg.norm(p0r.reshape(-1, 2) - p0.reshape(-1, 2), axis=1)
                xi = np.round(p1[:, 0]).astype(np.int64)
                yi = np.round(p1[:, 1]).astype(np.int64)
                inside = (xi >= 0) & (yi >= 0) & (xi < w) & (yi < h)
                in_mask = np.zeros_like(inside)
                in_mask[inside] = m_t[yi[inside], xi[inside]] > 0
                ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < self.p.fb_max_px) & in_mask
                cur[t, idx[ok]] = p1[ok]
                alive[idx[~ok]] = False
            n_alive = int(alive.sum())
            if n_alive < self.p.reseed_fraction * self.p.max_tracks:
                new = self._seed(grays[t], m_t, cur[t, alive], self.p.max_tracks - n_alive)
                if len(new):
                    block = np.full((T, len(new), 2), np.nan, np.float32)
                    block[t] = new
                    blocks.append(block)
                    alive = np.concatenate([alive, np.ones(len(new), bool)])
        uv = np.concatenate(blocks, axis=1) if len(blocks) > 1 else blocks[0]
        return Tracks2D(uv=uv, visible=np.all(np.isfinite(uv), axis=-1))


def normalize_local_contrast(grays: np.ndarray, sigma_px: float, floor: float = 5.0) -> np.ndarray:
    """(T,H,W) uint8 -> (T,H,W) uint8: 128 + 40 (g - mean) / sqrt(var + floor^2), mean and var Gaussian-local
    (scale ``sigma_px``). Keeps texture, removes slow shading; ``floor`` (grey levels) keeps flat regions flat."""
    out = np.empty_like(grays)
    for t in range(grays.shape[0]):  # one OpenCV filter per frame (whole images, not pixels)
        g = grays[t].astype(np.float32)
        m = cv2.GaussianBlur(g, (0, 0), sigma_px)
        v = cv2.GaussianBlur(g * g, (0, 0), sigma_px) - m * m
        out[t] = np.clip(128.0 + 40.0 * (g - m) / np.sqrt(np.maximum(v, 0.0) + floor * floor), 0, 255)
    return out


def lift_tracks(uv: np.ndarray, visible: np.ndarray, depths: np.ndarray, K: np.ndarray,
                edge_m: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame 3D points of pixel tracks.

    Args:
        uv: (T, M, 2) pixels; visible: (T, M); depths: (T, H, W) metres (0 = missing) or uint16 mm;
        K: (3, 3) or (T, 3, 3) intrinsics; edge_m: a track is dropped where the depth range of its 3x3
            neighbourhood exceeds this (mixed foreground/background depth at silhouettes).

    Returns:
        points (T, M, 3) (NaN where not visible) and visible (T, M): input visibility and valid depth.
    """
    uv = np.asarray(uv, float)
    visible = np.asarray(visible, bool)
    T, M = visible.shape
    _, h, w = depths.shape
    scale = 1e-3 if depths.dtype == np.uint16 else 1.0
    bad = visible & ~np.all(np.isfinite(uv), axis=-1)
    if bad.any():
        t, m = np.argwhere(bad)[0]
        raise H2AError(f"frame {t}: tracker returned a non-finite position for visible track {m}")
    xi = np.clip(np.round(np.nan_to_num(uv[..., 0])).astype(np.int64), 1, w - 2)
    yi = np.clip(np.round(np.nan_to_num(uv[..., 1])).astype(np.int64), 1, h - 2)
    tt = np.broadcast_to(np.arange(T)[:, None], (T, M))
    offs = np.array([-1, 0, 1])
    patch = depths[tt[..., None, None], yi[..., None, None] + offs[:, None], xi[..., None, None] + offs[None, :]]
    patch = patch.reshape(T, M, 9).astype(np.float32) * scale
    z = patch[..., 4]
    valid = np.all(patch > 0, axis=-1) & (patch.max(-1) - patch.min(-1) < edge_m)
    vis = visible & valid & (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1)
    K = np.broadcast_to(np.asarray(K, float), (T, 3, 3))
    fx, fy = K[:, 0, 0][:, None], K[:, 1, 1][:, None]
    cx, cy = K[:, 0, 2][:, None], K[:, 1, 2][:, None]
    X = (uv[..., 0] - cx) / fx * z
    Y = (uv[..., 1] - cy) / fy * z
    pts = np.stack([X, Y, z], axis=-1)
    return np.where(vis[..., None], pts, np.nan), vis


def backproject_mask(mask: np.ndarray, depth: np.ndarray, K: np.ndarray, max_points: int | None = None,
                     rng: np.random.Generator | None = None) -> np.ndarray:
    """(N, 3) camera-frame points of the mask's pixels with depth (optionally a random subset)."""
    ys, xs = np.nonzero(mask & (depth > 0))
    if max_points is not None and xs.size > max_points:
        pick = (rng or np.random.default_rng(0)).choice(xs.size, max_points, replace=False)
        xs, ys = xs[pick], ys[pick]
    z = depth[ys, xs].astype(float)
    return np.column_stack([(xs - K[0, 2]) / K[0, 0] * z, (ys - K[1, 2]) / K[1, 1] * z, z])
