"""Point-cloud perception from RGB-D cameras (issue 6 item 1): numpy/scipy, no LeafSystem.

Pipeline (all world frame W, z up, table top horizontal):

1. :func:`depth_to_points` back-projects each camera's depth image (pinhole intrinsics, metres along the
   optical axis; 0/inf = no return) and poses it by X_WC; clouds of all cameras are fused;
2. :func:`crop` to the workspace box, :func:`voxel_downsample` (one point per cell: the cell's mean);
3. :func:`self_filter`: points within ``margin`` of the robot's collision spheres at the measured
   configuration are dropped;
4. :func:`find_table`: the dominant horizontal plane (histogram of heights, least-squares refined); the
   points on it and below it are removed;
5. :func:`cluster`: connected components of the occupied voxels above the table; clusters that join touching
   objects are split on finer grids (:func:`split_merged_clusters`);
6. :func:`match_objects`: clusters assigned to the task objects by size (height and footprint vs the
   object catalogue's bounds; Hungarian assignment), optionally by colour; each match is refined by a
   planar (x, y, yaw) ICP of the object's model points against the cluster, which gives the object pose
   X_WO and a centroid that does not lean towards the cameras.

``segment_by_labels`` is the privileged alternative (sim label images), used only when a config asks.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from scipy import ndimage
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree


@dc.dataclass
class PerceptionParams:
    crop_min: tuple[float, float, float] = (-0.3, -0.8, -0.05)
    crop_max: tuple[float, float, float] = (1.2, 0.8, 1.0)
    voxel: float = 0.005  # m
    depth_min: float = 0.1
    depth_max: float = 3.0
    self_filter_margin: float = 0.02  # m beyond the robot spheres
    table_tolerance: float = 0.008  # points within this of the table plane belong to it
    cluster_voxel: float = 0.01  # m, connectivity grid of the clustering
    min_cluster_points: int = 30
    #: Weight of the colour difference (RGB in [0,1]) in the matching cost, per unit; 0 = size only.
    colour_weight: float = 0.0
    icp_iterations: int = 25
    icp_yaw_inits: int = 8
    model_points: int = 3000
    #: Objects 1–2 cm apart join into one cluster on the ``cluster_voxel`` grid (PrepareTable OOD seed 103: the
    #: deep bowl and the cookie box, 0.31 m across). A cluster matched worse than ``split_cost`` and wider than
    #: ``split_footprint_ratio`` × its object's footprint is split on these finer grids, in turn, and the split is
    #: kept when the assignment's total cost falls (:func:`split_merged_clusters`).
    split_voxels: tuple[float, ...] = (0.0075, 0.005)
    split_cost: float = 0.3
    split_footprint_ratio: float = 1.25


# ----------------------------------------------------------------------------------------------------
# Clouds from depth
# ----------------------------------------------------------------------------------------------------


def depth_to_points(depth: np.ndarray, fx: float, fy: float, cx: float, cy: float, X_WC: np.ndarray,
                    depth_min: float = 0.1, depth_max: float = 3.0, rgb: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray | None]:
    """(H,W) depth (m) -> (N,3) world points of the valid pixels (and their (N,3) colours in [0,1])."""
    d = np.asarray(depth, float).reshape(depth.shape[0], depth.shape[1])
    v, u = np.nonzero(np.isfinite(d) & (d > depth_min) & (d < depth_max))
    z = d[v, u]
    p_C = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1)
    X = np.asarray(X_WC, float)
    p_W = p_C @ X[:3, :3].T + X[:3, 3]
    colours = None
    if rgb is not None:
        colours = np.asarray(rgb)[v, u, :3].astype(float) / 255.0
    return p_W, colours


def crop(points: np.ndarray, lo, hi, *extra: np.ndarray):
    keep = np.all((points >= np.asarray(lo)) & (points <= np.asarray(hi)), axis=1)
    return (points[keep],) + tuple(e[keep] for e in extra)


def voxel_downsample(points: np.ndarray, voxel: float, colours: np.ndarray | None = None):
    """One point per occupied voxel (the mean of its points); colours averaged alike."""
    if len(points) == 0:
        return points, colours
    keys = np.floor(points / voxel).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    flat = np.ravel_multi_index(keys.T, dims)
    uniq, inv, counts = np.unique(flat, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    out = np.stack([np.bincount(inv, points[:, k], len(uniq)) for k in range(3)], axis=1) / counts[:, None]
    if colours is not None:
        colours = np.stack([np.bincount(inv, colours[:, k], len(uniq)) for k in range(3)], axis=1) / counts[:, None]
    return out, colours


def self_filter(points: np.ndarray, sphere_centres: np.ndarray, sphere_radii: np.ndarray, margin: float) -> np.ndarray:
    """Mask of the points outside every robot sphere inflated by ``margin``; centres (S,3), radii (S,)."""
    keep = np.ones(len(points), bool)
    if len(sphere_radii) == 0 or len(points) == 0:
        return keep
    reach = sphere_radii.max() + margin
    near = np.flatnonzero(np.all((points >= sphere_centres.min(axis=0) - reach)
                                 & (points <= sphere_centres.max(axis=0) + reach), axis=1))
    if len(near) == 0:  # the robot is away from every point (a mobile base far from the table)
        return keep
    d, i = cKDTree(sphere_centres).query(points[near], k=min(8, len(sphere_radii)))
    d, i = d.reshape(len(near), -1), i.reshape(len(near), -1)
    inside = np.any(d <= sphere_radii[i] + margin, axis=1)
    keep[near[inside]] = False
    return keep


# ----------------------------------------------------------------------------------------------------
# Table and clusters
# ----------------------------------------------------------------------------------------------------


def find_table(points: np.ndarray, tolerance: float = 0.008, bin_size: float = 0.004) -> tuple[np.ndarray, float] | None:
    """The dominant horizontal plane: (unit normal n, offset c) with n·p = c on it, or None."""
    if len(points) < 50:
        return None
    z = points[:, 2]
    bins = np.arange(z.min(), z.max() + 2 * bin_size, bin_size)
    hist, edges = np.histogram(z, bins=bins)
    k = int(np.argmax(hist))
    z0 = 0.5 * (edges[k] + edges[k + 1])
    near = np.abs(z - z0) < tolerance
    if near.sum() < 0.05 * len(points):
        return None
    # Least-squares plane z = a x + b y + c through the near points (allows a small tilt).
    P = points[near]
    A = np.c_[P[:, 0], P[:, 1], np.ones(len(P))]
    (a, b, c), *_ = np.linalg.lstsq(A, P[:, 2], rcond=None)
    n = np.array([-a, -b, 1.0])
    scale = np.linalg.norm(n)
    return n / scale, c / scale


def above_table(points: np.ndarray, plane, tolerance: float) -> np.ndarray:
    """Mask of the points more than ``tolerance`` above the plane."""
    n, c = plane
    return points @ n - c > tolerance


def cluster(points: np.ndarray, voxel: float = 0.01, min_points: int = 30) -> list[np.ndarray]:
    """Index arrays of the connected components (26-connected occupied voxels), largest first."""
    if len(points) == 0:
        return []
    keys = np.floor(points / voxel).astype(np.int64)
    base = keys.min(axis=0)
    k = keys - base
    grid = np.zeros(tuple(k.max(axis=0) + 1), bool)
    grid[tuple(k.T)] = True
    labels, n = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))
    lab = labels[tuple(k.T)]
    out = [np.flatnonzero(lab == i) for i in range(1, n + 1)]
    out = [o for o in out if len(o) >= min_points]
    return sorted(out, key=len, reverse=True)


# ----------------------------------------------------------------------------------------------------
# Matching to task objects
# ----------------------------------------------------------------------------------------------------


@dc.dataclass
class ObjectModel:
    """What perception knows of a task object: its catalogue bounds, model points and colour."""

    name: str  # scenario object name
    aabb_min: np.ndarray  # body frame B (origin at the bottom centre, z up)
    aabb_max: np.ndarray
    points_B: np.ndarray  # (K,3) surface samples in B
    rgb: np.ndarray | None = None

    @classmethod
    def from_catalogue(cls, name: str, model: str, n: int = 3000) -> "ObjectModel":
        from h2a_drake.assets.objects import object_info, sample_points

        info = object_info(model)
        return cls(name, np.asarray(info.aabb_min, float), np.asarray(info.aabb_max, float),
                   sample_points(model, n, seed=0), np.asarray(info.rgb, float) if info.rgb is not None else None)

    @property
    def height(self) -> float:
        return float(self.aabb_max[2] - self.aabb_min[2])

    @property
    def footprint(self) -> float:
        return float(np.linalg.norm(self.aabb_max[:2] - self.aabb_min[:2]))

    @property
    def centroid_B(self) -> np.ndarray:
        return self.points_B.mean(axis=0)


@dc.dataclass
class ObjectEstimate:
    name: str
    X_WO: np.ndarray  # (4,4): yaw about z + position of the object's frame (bottom centre) on the table
    centroid_W: np.ndarray  # (3,) the model's centroid at X_WO
    points: np.ndarray  # (N,3) the cluster
    fit_rms: float  # m, rms of observed points to the posed model
    cost: float  # matching cost
    cluster_index: int = -1


def _cluster_features(P: np.ndarray, table_z: float) -> tuple[float, float]:
    """(height above the table, footprint diagonal of the xy extent along the principal axes)."""
    height = float(P[:, 2].max() - table_z)
    xy = P[:, :2] - P[:, :2].mean(axis=0)
    if len(xy) > 2:
        _, _, Vt = np.linalg.svd(xy, full_matrices=False)
        xy = xy @ Vt.T
    return height, float(np.linalg.norm(xy.max(axis=0) - xy.min(axis=0)))


def fit_planar_pose(P: np.ndarray, model: ObjectModel, table_z: float, iterations: int = 25, yaw_inits: int = 8,
                    max_points: int = 400) -> tuple[np.ndarray, float]:
    """(x, y, yaw) ICP of the model on the observed cluster P (object upright on the table at table_z).

    Each observed point is matched to its nearest posed model point (partial views are fine); the 2-D
    rigid transform is solved in closed form. Returns (X_WO (4,4), rms).
    """
    M = model.points_B
    tree = _model_tree(model)
    best = None
    P_all = P
    if len(P) > max_points:
        P = P[np.linspace(0, len(P) - 1, max_points).round().astype(int)]
    c0 = P[:, :2].mean(axis=0)
    for yaw0 in np.linspace(0.0, 2 * np.pi, yaw_inits, endpoint=False):
        yaw, t = yaw0, c0 - _rot2(yaw0) @ model.centroid_B[:2]
        for _ in range(iterations):
            # Observed points into the model frame: p_B = R^T (p_W - t), z relative to the table.
            R = _rot2(yaw)
            q = np.c_[(P[:, :2] - t) @ R, P[:, 2] - table_z]
            _, idx = tree.query(q)
            m = M[idx]
            # Solve min Σ |R m_xy + t - p_xy|² (2-D Procrustes).
            mc, pc = m[:, :2].mean(axis=0), P[:, :2].mean(axis=0)
            H = (m[:, :2] - mc).T @ (P[:, :2] - pc)
            yaw = float(np.arctan2(H[0, 1] - H[1, 0], H[0, 0] + H[1, 1]))
            t = pc - _rot2(yaw) @ mc
        R = _rot2(yaw)
        q = np.c_[(P[:, :2] - t) @ R, P[:, 2] - table_z]
        d, _ = tree.query(q)
        rms = float(np.sqrt(np.mean(d ** 2)))
        if best is None or rms < best[1]:
            best = ((yaw, t), rms)
    (yaw, t), _ = best
    q = np.c_[(P_all[:, :2] - t) @ _rot2(yaw), P_all[:, 2] - table_z]
    d, _ = tree.query(q)
    rms = float(np.sqrt(np.mean(d ** 2)))
    X = np.eye(4)
    X[:2, :2] = _rot2(yaw)
    X[:2, 3] = t
    X[2, 3] = table_z
    return X, rms


_TREES: dict = {}


def _model_tree(model: ObjectModel) -> cKDTree:
    key = id(model.points_B)
    if key not in _TREES:
        _TREES[key] = cKDTree(model.points_B)
    return _TREES[key]


def _rot2(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def _match_costs(points: np.ndarray, clusters: list[np.ndarray], models: list[ObjectModel], table_z: float,
                 params: PerceptionParams, colours: np.ndarray | None) -> tuple[np.ndarray, list]:
    """(models × clusters) matching cost: height and footprint against the catalogue's (relative), plus colour;
    and the clusters' (height, footprint)."""
    feats = [_cluster_features(points[c], table_z) for c in clusters]
    cost = np.zeros((len(models), len(clusters)))
    for i, m in enumerate(models):
        for j, (h, f) in enumerate(feats):
            cost[i, j] = abs(h - m.height) / max(m.height, 0.02) + abs(f - m.footprint) / max(m.footprint, 0.02)
            if params.colour_weight > 0 and colours is not None and m.rgb is not None:
                cost[i, j] += params.colour_weight * np.linalg.norm(colours[clusters[j]].mean(axis=0) - m.rgb[:3])
    return cost, feats


def split_merged_clusters(points: np.ndarray, clusters: list[np.ndarray], models: list[ObjectModel],
                          table_z: float, params: PerceptionParams,
                          colours: np.ndarray | None = None) -> list[np.ndarray]:
    """Clusters in which touching objects were joined, split into their objects.

    On each grid of ``params.split_voxels`` in turn, every cluster that the size match assigns worse than
    ``split_cost`` and that is wider than ``split_footprint_ratio`` × its object's footprint is labelled again on
    that finer grid; the pieces replace it when the assignment's total cost falls. A cluster matched well, or
    no wider than its object (a mug tree's thin branches), is never split."""
    if not clusters or not models:
        return clusters
    for voxel in params.split_voxels:
        cost, feats = _match_costs(points, clusters, models, table_z, params, colours)
        rows, cols = linear_sum_assignment(cost)
        split = {int(j) for i, j in zip(rows, cols) if cost[i, j] > params.split_cost
                 and feats[j][1] > params.split_footprint_ratio * models[i].footprint}
        if not split:
            return clusters
        pieces, changed = [], False
        for j, c in enumerate(clusters):
            sub = cluster(points[c], voxel, params.min_cluster_points) if j in split else []
            if len(sub) > 1:
                pieces.extend(c[s] for s in sub)
                changed = True
            else:
                pieces.append(c)
        if not changed:
            continue
        cost2, _ = _match_costs(points, pieces, models, table_z, params, colours)
        rows2, cols2 = linear_sum_assignment(cost2)
        if cost2[rows2, cols2].sum() < cost[rows, cols].sum():
            clusters = sorted(pieces, key=len, reverse=True)
    return clusters


def match_objects(points: np.ndarray, clusters: list[np.ndarray], models: list[ObjectModel], table_z: float,
                  params: PerceptionParams, colours: np.ndarray | None = None) -> dict[str, ObjectEstimate]:
    """Assigns clusters to task objects by size (and colour), then fits each object's planar pose.

    ``clusters`` should already have been through :func:`split_merged_clusters` (``perceive`` does that): the
    estimates' ``cluster_index`` refers to this list."""
    if not clusters or not models:
        return {}
    cost, _ = _match_costs(points, clusters, models, table_z, params, colours)
    rows, cols = linear_sum_assignment(cost)
    out = {}
    for i, j in zip(rows, cols):
        m = models[i]
        P = points[clusters[j]]
        X, rms = fit_planar_pose(P, m, table_z, params.icp_iterations, params.icp_yaw_inits)
        centroid = X[:3, :3] @ m.centroid_B + X[:3, 3]
        out[m.name] = ObjectEstimate(m.name, X, centroid, P, rms, float(cost[i, j]), int(j))
    return out


def segment_by_labels(points: np.ndarray, labels: np.ndarray, label_of: dict[str, int]) -> dict[str, np.ndarray]:
    """Privileged segmentation: points whose render label is each object's label (sim only)."""
    return {name: points[labels == lab] for name, lab in label_of.items()}


@dc.dataclass
class PerceptionResult:
    scene: np.ndarray  # (N,3) fused, cropped, voxelised, self-filtered (table included)
    table: tuple | None  # (n, c) plane
    objects: dict  # name -> ObjectEstimate
    others: np.ndarray  # (K,3) points above the table not matched to any task object (obstacles)


def perceive(clouds: list[tuple[np.ndarray, np.ndarray | None]], models: list[ObjectModel], params: PerceptionParams,
             robot_spheres: tuple[np.ndarray, np.ndarray] | None = None) -> PerceptionResult:
    """The whole pipeline on already back-projected per-camera (points, colours) pairs."""
    pts = np.vstack([c[0] for c in clouds]) if clouds else np.zeros((0, 3))
    have_rgb = clouds and all(c[1] is not None for c in clouds)
    cols = np.vstack([c[1] for c in clouds]) if have_rgb else None
    if cols is not None:
        pts, cols = crop(pts, params.crop_min, params.crop_max, cols)
    else:
        (pts,) = crop(pts, params.crop_min, params.crop_max)
    pts, cols = voxel_downsample(pts, params.voxel, cols)
    if robot_spheres is not None:
        keep = self_filter(pts, robot_spheres[0], robot_spheres[1], params.self_filter_margin)
        pts = pts[keep]
        cols = cols[keep] if cols is not None else None
    table = find_table(pts, params.table_tolerance)
    if table is None:
        above = np.ones(len(pts), bool)
        table_z = float(pts[:, 2].min()) if len(pts) else 0.0
    else:
        above = above_table(pts, table, params.table_tolerance)
        table_z = float(table[1] / table[0][2])
    P = pts[above]
    C = cols[above] if cols is not None else None
    clusters = cluster(P, params.cluster_voxel, params.min_cluster_points)
    clusters = split_merged_clusters(P, clusters, models, table_z, params, C)
    objects = match_objects(P, clusters, models, table_z, params, C)
    used = np.zeros(len(P), bool)
    for est in objects.values():
        used[clusters[est.cluster_index]] = True
    return PerceptionResult(pts, table, objects, P[~used])
