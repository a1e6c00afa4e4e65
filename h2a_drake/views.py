"""Meshcat views of a plan: the perceived clouds, the steering particles as they denoise, the planned path.

Everything goes under ``/h2a`` in Drake's Meshcat (``pydrake.geometry.Meshcat``), so the scene the station
draws stays untouched; with a recording (``Meshcat.StartRecording``) the particle steps play back as an
animation before the robot moves, and ``Meshcat.StaticHtml()`` keeps all of it in a self-contained replay.
"""

from __future__ import annotations

import numpy as np

ROOT = "/h2a"


class ParticleHistory:
    """The particles' assembled TCP paths and scores S at each scoring (one per reverse step for steering).

    Pass :meth:`record` as a :class:`~h2a_drake.steering.compose.CompositionProblem` ``observer``."""

    def __init__(self, max_points_per_particle: int = 16):
        self.steps: list[tuple[np.ndarray, np.ndarray]] = []  # (M, P, 3) TCP points, (M,) scores
        self._p = max_points_per_particle

    def record(self, assembly, scores: np.ndarray) -> None:
        X = np.concatenate(assembly.X_WE, axis=1)  # (M, H_total, 4, 4)
        idx = np.unique(np.linspace(0, X.shape[1] - 1, min(self._p, X.shape[1])).round().astype(int))
        self.steps.append((X[:, idx][..., :3, 3].copy(), np.asarray(scores, float).copy()))


def score_colours(scores: np.ndarray) -> np.ndarray:
    """(M,) scores -> (M, 3) uint8 colours from red (worst of the step) to green (best); -inf is grey."""
    s = np.asarray(scores, float)
    ok = np.isfinite(s)
    out = np.full((len(s), 3), 128, np.uint8)
    if ok.any():
        lo, hi = s[ok].min(), s[ok].max()
        u = (s[ok] - lo) / (hi - lo) if hi > lo else np.ones(ok.sum())
        out[ok] = np.stack([255 * (1 - u), 255 * u, 40 * np.ones_like(u)], -1).astype(np.uint8)
    return out


def _cloud(points: np.ndarray, rgb: np.ndarray | None):
    from pydrake.perception import BaseField, Fields, PointCloud

    pts = np.asarray(points, np.float32).reshape(-1, 3)
    pc = PointCloud(len(pts), Fields(BaseField.kXYZs | BaseField.kRGBs) if rgb is not None else Fields(BaseField.kXYZs))
    pc.mutable_xyzs()[:] = pts.T
    if rgb is not None:
        pc.mutable_rgbs()[:] = np.asarray(rgb, np.uint8).reshape(-1, 3).T
    return pc


def publish_clouds(meshcat, scene: np.ndarray, objects: dict) -> None:
    """The perceived scene cloud (grey) and each object's cloud (its own colour)."""
    from pydrake.geometry import Rgba

    meshcat.SetObject(f"{ROOT}/clouds/scene", _cloud(scene, None), 0.003, Rgba(0.6, 0.6, 0.6, 1.0))
    palette = [(0.1, 0.5, 0.9), (0.95, 0.6, 0.1), (0.6, 0.2, 0.8), (0.2, 0.7, 0.3)]
    for i, (name, pts) in enumerate(sorted(objects.items())):
        if len(pts):
            meshcat.SetObject(f"{ROOT}/clouds/{name}", _cloud(pts, None), 0.004, Rgba(*palette[i % 4], 1.0))


def publish_particles(meshcat, history: ParticleHistory) -> list[str]:
    """One point cloud per scoring step (the particles' TCP paths, coloured by that step's S); only the
    last step is visible. Returns the paths, in step order."""
    paths = []
    for k, (pts, scores) in enumerate(history.steps):
        M, P, _ = pts.shape
        rgb = np.repeat(score_colours(scores), P, axis=0)
        path = f"{ROOT}/steering/step_{k:02d}"
        meshcat.SetObject(path, _cloud(pts.reshape(-1, 3), rgb), 0.006)
        meshcat.SetProperty(path, "visible", k == len(history.steps) - 1)
        paths.append(path)
    return paths


def animate_particles(meshcat, paths: list[str], seconds_per_step: float = 0.1) -> None:
    """In the current recording, shows the particle steps one after the other from t = 0, then the last."""
    if not paths:
        return
    animation = meshcat.get_mutable_recording()
    for j in range(len(paths)):
        frame = animation.frame(j * seconds_per_step)
        for k, path in enumerate(paths):
            animation.SetProperty(frame, path, "visible", k == j)


def publish_plan(meshcat, tcp_points: np.ndarray) -> None:
    """The planned TCP path (N, 3) as a line."""
    from pydrake.geometry import Rgba

    pts = np.asarray(tcp_points, float).reshape(-1, 3)
    if len(pts) >= 2:
        meshcat.SetLine(f"{ROOT}/plan/tcp", pts.T, 3.0, Rgba(0.1, 0.3, 1.0, 1.0))
