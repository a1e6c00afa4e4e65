"""From an RGB-D recording and two prompts to an object–object trajectory X_BA(h) (``h2a extract``).

Pipeline (paper §3, appendix Alg. 1–2): segmentation of tool and target from their prompts
(:mod:`~h2a_drake.video.segmentation`; the tool mask is carried through the video, the target is taken as
static and segmented on the first frame) -> LK tracks inside the tool mask
(:mod:`~h2a_drake.video.tracking`) lifted to 3D and to the world with each frame's X_WC -> ``fit_tracks``
(RANSAC + Kabsch per frame, temporal smoothing) -> target frame B and tool frame A from their own points
(``object_frame_from_points``: centroid x, y, the cloud's bottom z, world axes) -> X_BA(h) = X_WB^-1 X_W(h) X_WA0 -> trimmed to the
interaction (from the first frame whose tool origin is within the task's threshold of its final position;
the final frame is the last one, or, with ``trim_end_still_s``, the end of the last held pose).

Extraction reads the recording and the prompts only; never a ground-truth file.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from h2a_drake.errors import H2AError
from h2a_drake.io import save_npz_atomic
from h2a_drake.video.fitting import CLOUD_FRAME, FitParams, FitResult, fit_tracks, interaction_end, object_frame_from_points, \
    tool_in_target, trim_to_interaction
from h2a_drake.video.geometry import apply_transforms, invert_transforms
from h2a_drake.video.recording import Recording, open_recording
from h2a_drake.video.segmentation import GrabCutSegmenter, Prompt, Segmenter, parse_prompt, segment_first_frame
from h2a_drake.video.tracking import LucasKanadeTracker, PointTracker, backproject_mask, lift_tracks

DEFAULT_TRIM_M = 0.18


@dataclass(frozen=True)
class ExtractParams:
    # synthetic-render noise is ~1-2 mm: a fixed 5 mm RANSAC threshold beats the adaptive one tuned for
    # real trackers' cm-level noise (measured on the project's synthetic demos)
    fit: FitParams = field(default_factory=lambda: FitParams(threshold=0.005, adaptive_k=0.0))
    trim_threshold_m: float | None = None  # None: the scenario's task_params.trim_threshold_m, else 0.18
    trim_end_still_s: float | None = None  # None: the scenario's task_params.trim_end_still_s, else 0
    cloud_points: int = 2048  # points kept in P_A and P_B
    cloud_frames: int = 6  # frames whose tool mask is fused into P_A (mapped back by the fitted motion)
    min_tracks: int = 3
    seed: int = 0


@dataclass
class Extraction:
    """Result of :func:`extract` (all poses 4x4, world frame W unless noted).

    P_A (N,3) tool points in A; P_B (N,3) target points in B; X_BA (H',4,4) kept frames ``frames`` (H',);
    X_WA0, X_WB; fit (FitResult over all H frames); points/visible (H,M,3)/(H,M) world tracks; timings."""

    P_A: np.ndarray
    P_B: np.ndarray
    X_BA: np.ndarray
    frames: np.ndarray
    X_WA0: np.ndarray
    X_WB: np.ndarray
    X_BA_all: np.ndarray
    fit: FitResult
    points_W: np.ndarray
    visible: np.ndarray
    trim_threshold_m: float
    metadata: dict
    timings: dict

    def arrays(self) -> dict:
        return dict(P_A=self.P_A, P_B=self.P_B, X_BA=self.X_BA, frames=self.frames, X_WA0=self.X_WA0, X_WB=self.X_WB,
                    X_BA_all=self.X_BA_all, X_W_raw=self.fit.X_W_raw, X_W_smooth=self.fit.X_W_smooth,
                    inliers=self.fit.inliers, points_W=self.points_W.astype(np.float32), visible=self.visible,
                    trim_threshold_m=self.trim_threshold_m, trim_start=int(self.frames[0]), cloud_frame=CLOUD_FRAME,
                    synthetic=str(self.metadata.get("synthetic", "")).lower() == "true",
                    task=str(self.metadata.get("task", "")), variant=str(self.metadata.get("variant", "")))


def _scenario_task_params(metadata: dict):
    """The recording's task/variant scenario ``task_params`` (from its metadata), or None."""
    task, variant = metadata.get("task"), metadata.get("variant")
    if task and variant:
        from h2a_drake.config import load_scenario
        from h2a_drake.paths import DIAGRAMS_DIR

        path = DIAGRAMS_DIR / f"{task}.scenarios.yaml"
        if path.is_file():
            try:
                return load_scenario(path, variant).task_params
            except H2AError:
                pass
    return None


def trim_threshold_for(metadata: dict, override: float | None) -> float:
    """The trim threshold: ``override``, else the recording's task/variant scenario value, else 0.18 m."""
    if override is not None:
        return float(override)
    tp = _scenario_task_params(metadata)
    return DEFAULT_TRIM_M if tp is None else float(tp.trim_threshold_m)


def trim_end_still_for(metadata: dict, override: float | None) -> float:
    """The still window (s) that ends the interaction: ``override``, else the scenario's, else 0 (last frame)."""
    if override is not None:
        return float(override)
    tp = _scenario_task_params(metadata)
    return 0.0 if tp is None else float(tp.trim_end_still_s)


def extract(recording: Recording | str | os.PathLike, tool: Prompt | str, target: Prompt | str,
            params: ExtractParams = ExtractParams(), segmenter_factory=None,
            tracker: PointTracker | None = None) -> Extraction:
    """Runs segmentation -> tracking -> fitting -> X_BA on one recording (see the module docstring).

    Raises:
        H2AError naming the recording and the frame: missing depth, mismatched image sizes, an empty mask,
        fewer than ``min_tracks`` visible tracks in a frame, a truncated MCAP.
    """
    rec = recording if isinstance(recording, Recording) else open_recording(recording)
    tool = parse_prompt(tool) if isinstance(tool, str) else tool
    target = parse_prompt(target) if isinstance(target, str) else target
    tracker = tracker or LucasKanadeTracker()
    timings = {}
    t0 = time.perf_counter()
    T = len(rec)
    if T < 2:
        raise H2AError(f"{rec.path}: frame {T}: a recording needs at least 2 frames, it has {T}")
    first = rec.frame(0)
    h, w = first.depth.shape
    K = first.K
    make = segmenter_factory or (lambda K: GrabCutSegmenter(fx=float(K[0, 0])))
    seg_tool, seg_target = make(K), make(K)
    where0 = f"{rec.path}: frame 0"
    tool_mask0 = segment_first_frame(seg_tool, first.rgb, first.depth, tool, where0, "tool")
    target_mask = segment_first_frame(seg_target, first.rgb, first.depth, target, where0, "target")
    grays = np.empty((T, h, w), np.uint8)
    depths = np.empty((T, h, w), np.uint16)
    masks = np.empty((T, h, w), bool)
    X_WC = np.empty((T, 4, 4))
    Ks = np.empty((T, 3, 3))
    for t in range(T):
        f = first if t == 0 else rec.frame(t)
        if f.depth.shape != (h, w):
            raise H2AError(f"{rec.path}: frame {t}: image size {f.depth.shape[1]}x{f.depth.shape[0]} differs from "
                           f"frame 0's {w}x{h}")
        grays[t] = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
        depths[t] = np.clip(np.round(f.depth * 1e3), 0, 65535).astype(np.uint16)
        masks[t] = tool_mask0 if t == 0 else seg_tool.update(f.rgb, f.depth)
        if not masks[t].any():
            raise H2AError(f"{rec.path}: frame {t}: tool mask is empty (the tool was lost; prompt {tool})")
        X_WC[t], Ks[t] = f.X_WC, f.K
    timings["read_segment_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    tr = tracker.track(grays, masks)
    pts_C, vis = lift_tracks(tr.uv, tr.visible, depths, Ks)
    timings["track_s"] = time.perf_counter() - t1
    n_vis = vis.sum(1)
    few = np.flatnonzero(n_vis < params.min_tracks)
    if few.size:
        raise H2AError(f"{rec.path}: frame {few[0]}: only {n_vis[few[0]]} visible tool tracks (at least "
                       f"{params.min_tracks} needed; {few.size} such frames)")
    pts_W = np.where(vis[..., None], np.einsum("tij,tmj->tmi", X_WC[:, :3, :3], np.nan_to_num(pts_C))
                     + X_WC[:, None, :3, 3], np.nan)
    t2 = time.perf_counter()
    try:
        fit = fit_tracks(pts_W, vis, np.eye(4), params.fit)
    except H2AError as e:
        raise H2AError(f"{rec.path}: {e}") from None
    timings["fit_s"] = time.perf_counter() - t2
    rng = np.random.default_rng(params.seed)
    # Tool cloud: frame-0 mask plus a few later frames mapped back to frame 0 by the fitted motion.
    ero = np.ones((5, 5), np.uint8)
    clouds = []
    for t in np.unique(np.linspace(0, T - 1, max(params.cloud_frames, 1)).round().astype(int)):
        m = cv2.erode(masks[t].astype(np.uint8), ero) > 0
        p_C = backproject_mask(m, depths[t].astype(np.float32) * 1e-3, Ks[t], params.cloud_points, rng)
        p_W = p_C @ X_WC[t, :3, :3].T + X_WC[t, :3, 3]
        clouds.append(apply_transforms(invert_transforms(fit.X_W_smooth[t]), p_W))
    tool_W0 = np.concatenate(clouds)
    tool_W0 = _robust_cloud(tool_W0, params.cloud_points, rng)
    p_C = backproject_mask(cv2.erode(target_mask.astype(np.uint8), ero) > 0, depths[0].astype(np.float32) * 1e-3, K,
                           4 * params.cloud_points, rng)
    if len(p_C) < 10 or len(tool_W0) < 10:
        raise H2AError(f"{rec.path}: frame 0: too few {'target' if len(p_C) < 10 else 'tool'} pixels with depth")
    target_W = _robust_cloud(p_C @ X_WC[0, :3, :3].T + X_WC[0, :3, 3], params.cloud_points, rng)
    X_WA0 = object_frame_from_points(tool_W0)
    X_WB = object_frame_from_points(target_W)
    P_A = apply_transforms(invert_transforms(X_WA0), tool_W0)
    P_B = apply_transforms(invert_transforms(X_WB), target_W)
    X_BA_all = tool_in_target(fit.X_W_smooth, X_WA0, X_WB)
    thr = trim_threshold_for(rec.metadata, params.trim_threshold_m)
    still_s = trim_end_still_for(rec.metadata, params.trim_end_still_s)
    end = interaction_end(X_BA_all, int(round(still_s * rec.fps))) if still_s > 0 else T - 1
    X_BA, start = trim_to_interaction(X_BA_all, thr, end=end)
    timings["total_s"] = time.perf_counter() - t0
    return Extraction(P_A=P_A, P_B=P_B, X_BA=X_BA, frames=np.arange(start, end + 1), X_WA0=X_WA0, X_WB=X_WB,
                      X_BA_all=X_BA_all, fit=fit, points_W=pts_W, visible=vis, trim_threshold_m=thr,
                      metadata=dict(rec.metadata), timings=timings)


#: An object's cloud is its largest DBSCAN cluster (open3d; ``CLUSTER_EPS_M`` apart, ``CLUSTER_MIN_POINTS``
#: neighbours): isolated strays are noise, and parts not connected to the object are dropped.
CLUSTER_EPS_M = 0.03
CLUSTER_MIN_POINTS = 6


def _robust_cloud(p: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """The largest connected cluster of ``p`` (strays dropped), at most ``n`` points.

    Until session 8 this dropped every point beyond 3x the median distance from the median point. That
    suits a compact object, but a mug tree's points lie mostly on its base disc, so the demos' tree clouds
    ended 9-24 cm up (median 22 cm), where the lowest branch leaves the post: half of them held no branch
    point, the rest 0.1-3 %, and the hang prior learnt with almost no branch in its conditioning.
    Connectivity keeps thin, far parts that belong to the object (a neighbour-density filter, tried too,
    removed half of a foreshortened branch's points)."""
    import open3d as o3d

    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) > CLUSTER_MIN_POINTS:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p.astype(np.float64)))
        labels = np.asarray(pc.cluster_dbscan(eps=CLUSTER_EPS_M, min_points=CLUSTER_MIN_POINTS))
        if (labels >= 0).any():
            p = p[labels == np.bincount(labels[labels >= 0]).argmax()]
    if len(p) > n:
        p = p[rng.choice(len(p), n, replace=False)]
    return p


def save_extraction(path: str | os.PathLike, ex: Extraction, source: str) -> None:
    save_npz_atomic(path, source=str(source), **ex.arrays())
