"""The collision world built from an observed point cloud (paper §4; issue 6 item 2).

Pipeline, built once per plan::

    cloud (N,3) world frame
      -> occupied cells of an axis-aligned octree's leaf level (cell edge ``resolution``, lattice aligned to
         the world origin, so that cell k spans [k·r, (k+1)·r) on each axis)
      -> a greedy merge of occupied cells into maximal boxes (their union is exactly the occupied cells)
      -> anchored Drake ``Box`` proximity geometries in a planning ``RobotDiagram`` (Panda only, its own
         plant: never the simulation plant), with the SRDF collision filters
      -> a :class:`pydrake.planning.SceneGraphCollisionChecker` over it, for Drake's own queries
         (collision checks, signed distance, MinimumDistanceLowerBoundConstraint in trajopt).

Why merge: registering anchored boxes in SceneGraph grows far worse than linearly with their number
(1,353 boxes 1.7 s; 4,799 boxes 41 s measured here), queries stay fast. The merge keeps the count below
``max_boxes`` (the resolution is coarsened by 1.5x until it does; SceneGraph's collision filter
keeps a pair table, so build time and memory grow with the square of the count). A dominant horizontal plane (the table)
becomes one box.

Beside the Drake world, :func:`brute_force_env_collision` checks a configuration by testing every occupied
cell against every robot collision primitive in numpy (the reference the benchmark compares against), and
:class:`DistanceField` gives a vectorised sphere-vs-distance-field check for scoring many particles.

Frames: W world, B robot base (panda_link0), E the hand's TCP, H the panda_hand body.
"""

from __future__ import annotations

import dataclasses as dc
import time

import numpy as np
from pydrake.geometry import Box, CollisionFilterDeclaration, GeometrySet, ProximityProperties, Role
from pydrake.math import RigidTransform
from pydrake.planning import RobotDiagramBuilder, SceneGraphCollisionChecker

from h2a_drake.errors import H2AError

# ----------------------------------------------------------------------------------------------------
# Parameters
# ----------------------------------------------------------------------------------------------------


@dc.dataclass
class CollisionWorldParams:
    """How the collision world is built from a cloud."""

    #: Octree leaf cell edge, m.
    resolution: float = 0.01
    #: Upper bound on the number of merged boxes; the resolution is coarsened by 1.5x until the merge fits.
    max_boxes: int = 600
    #: Cells with fewer points are treated as noise and left free.
    min_points_per_cell: int = 1
    #: Points outside this world-frame box are dropped (None: keep all), ``((xmin,ymin,zmin),(xmax,...))``.
    crop: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    #: Replace a dominant horizontal plane (table) by one box when its cells fill >= this fraction of their
    #: xy bounding rectangle (None: never).
    table_fill_ratio: float | None = 0.5
    #: A plane needs at least this fraction of the occupied cells to count as the table.
    table_min_fraction: float = 0.2
    #: Region around the robot's base, in the base frame, kept free of obstacles (the robot stands there:
    #: the table under it would otherwise touch the conservative capsule of panda_link1). None: none.
    base_keep_out: tuple[tuple[float, float, float], tuple[float, float, float]] | None = (
        (-0.12, -0.12, -0.25), (0.12, 0.12, 0.05))
    #: Robot-environment padding used by the checker's collision checks, m.
    env_padding: float = 0.0
    #: Self-collision padding, m.
    self_padding: float = 0.0
    #: Joint-space step of the checker's edge checks, rad.
    edge_step: float = 0.005
    #: Finger opening (total width between the fingers) the planning model holds, m.
    finger_width: float = 0.08


# ----------------------------------------------------------------------------------------------------
# Octree cells and merging
# ----------------------------------------------------------------------------------------------------


def occupied_cells(points: np.ndarray, resolution: float, min_points: int = 1) -> np.ndarray:
    """Integer keys (K,3) of the occupied leaf cells, sorted, unique; cell k spans [k·r, (k+1)·r)."""
    points = np.asarray(points, float)
    if points.ndim != 2 or points.shape[1] != 3:
        raise H2AError(f"a point cloud must be an (N,3) array, got shape {points.shape}")
    if not np.all(np.isfinite(points)):
        raise H2AError("the point cloud has NaN or infinite coordinates")
    if resolution <= 0:
        raise H2AError(f"resolution must be > 0, got {resolution}")
    if len(points) == 0:
        return np.zeros((0, 3), np.int64)
    keys = np.floor(points / resolution).astype(np.int64)
    base = keys.min(axis=0)
    k = keys - base
    dims = k.max(axis=0) + 1
    flat, counts = np.unique(np.ravel_multi_index(k.T, dims), return_counts=True)
    flat = flat[counts >= min_points]
    return np.stack(np.unravel_index(flat, dims), axis=1).astype(np.int64) + base


def merge_cells(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Greedy merge of occupied cells into boxes whose union is exactly the cells.

    Args:
        keys: (K,3) int cell keys.
    Returns:
        (lo, hi): (B,3) int each; box b covers the cells lo[b] <= k < hi[b].

    Each box grows from its first uncovered cell (lexicographic order) along x, then y, then z, as far as
    every cell it would take is occupied and not yet covered.
    """
    keys = np.asarray(keys, np.int64)
    if len(keys) == 0:
        return np.zeros((0, 3), np.int64), np.zeros((0, 3), np.int64)
    base = keys.min(axis=0)
    k = keys - base
    shape = tuple(k.max(axis=0) + 1)
    avail = np.zeros(shape, bool)
    avail[k[:, 0], k[:, 1], k[:, 2]] = True
    order = np.ravel_multi_index((k[:, 0], k[:, 1], k[:, 2]), shape)
    order.sort()
    flat = avail.reshape(-1)
    lo_list, hi_list = [], []
    nx, ny, nz = shape
    for idx in order:
        if not flat[idx]:
            continue
        x0, y0, z0 = np.unravel_index(idx, shape)
        row = avail[x0:, y0, z0]
        x1 = x0 + (int(np.argmin(row)) if not row.all() else len(row))
        y1 = y0 + 1
        while y1 < ny and avail[x0:x1, y1, z0].all():
            y1 += 1
        z1 = z0 + 1
        while z1 < nz and avail[x0:x1, y0:y1, z1].all():
            z1 += 1
        avail[x0:x1, y0:y1, z0:z1] = False
        lo_list.append((x0, y0, z0))
        hi_list.append((x1, y1, z1))
    lo = np.asarray(lo_list, np.int64) + base
    hi = np.asarray(hi_list, np.int64) + base
    return lo, hi


#: Two adjacent layers are one table straddling their boundary when the emptier holds at least this fraction of
#: the fuller's cells.
TABLE_STRADDLE_RATIO = 0.5


def _table_plane(keys: np.ndarray, params: CollisionWorldParams) -> tuple[np.ndarray, np.ndarray] | None:
    """Cells of a dominant horizontal layer that fill its xy rectangle -> (mask of those cells, box lo/hi)."""
    if params.table_fill_ratio is None or len(keys) < 100:
        return None
    zs, counts = np.unique(keys[:, 2], return_counts=True)
    # A table surface may straddle two layers (both then hold most of its xy cells): take the best single
    # layer or pair of adjacent layers. A layer above a table that only objects' feet occupy is not part of
    # it: counting it made the table box a cell thicker than the table, and kept fingers a cell above it.
    best = None
    for i, z in enumerate(zs):
        candidates = [([z], counts[i])]
        if i + 1 < len(zs) and zs[i + 1] == z + 1 and \
                min(counts[i], counts[i + 1]) >= TABLE_STRADDLE_RATIO * max(counts[i], counts[i + 1]):
            candidates.append(([z, z + 1], counts[i] + counts[i + 1]))
        for layers, n in candidates:
            if best is None or n > best[1]:
                best = (layers, n)
    layers, n = best
    if n < params.table_min_fraction * len(keys):
        return None
    mask = np.isin(keys[:, 2], layers)
    xy = np.unique(keys[mask, :2], axis=0)
    lo_xy, hi_xy = xy.min(axis=0), xy.max(axis=0) + 1
    area = np.prod(hi_xy - lo_xy)
    if len(xy) < params.table_fill_ratio * area:
        return None
    lo = np.array([lo_xy[0], lo_xy[1], min(layers)])
    hi = np.array([hi_xy[0], hi_xy[1], max(layers) + 1])
    # Every cell inside the table box is now covered by it.
    inside = np.all((keys >= lo) & (keys < hi), axis=1)
    return inside, np.stack([lo, hi])


def box_cells(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(K,3) keys of the cells that integer boxes [lo,hi) cover."""
    out = [np.stack(np.meshgrid(*[np.arange(a[k], b[k]) for k in range(3)], indexing="ij"), -1).reshape(-1, 3)
           for a, b in zip(lo, hi)]
    return np.vstack(out).astype(np.int64) if out else np.zeros((0, 3), np.int64)


def subtract_box(lo: np.ndarray, hi: np.ndarray, klo: np.ndarray, khi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Box [lo,hi) minus box [klo,khi), as at most 6 disjoint boxes."""
    lo, hi = np.asarray(lo).copy(), np.asarray(hi).copy()
    if np.any(khi <= lo) or np.any(klo >= hi):
        return [(lo, hi)]
    out = []
    for ax in range(3):
        if klo[ax] > lo[ax]:
            a, b = lo.copy(), hi.copy()
            b[ax] = klo[ax]
            out.append((a, b))
            lo[ax] = klo[ax]
        if khi[ax] < hi[ax]:
            a, b = lo.copy(), hi.copy()
            a[ax] = khi[ax]
            out.append((a, b))
            hi[ax] = khi[ax]
    return out


def cloud_to_boxes(points: np.ndarray, params: CollisionWorldParams,
                   keep_out_W: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Octree cells -> merged boxes, coarsening until at most ``params.max_boxes``.

    ``keep_out_W`` (lo, hi): a world-frame axis-aligned region left free (cells inside dropped, the table box
    split around it).

    Returns:
        (box_lo_W (B,3), box_hi_W (B,3) in metres, the resolution used, the cell keys (K,3) the boxes cover at
        that resolution: the occupied cells, less the keep-out, plus the table box's).
    """
    points = np.asarray(points, float)
    if params.crop is not None:
        lo, hi = np.asarray(params.crop[0], float), np.asarray(params.crop[1], float)
        points = points[np.all((points >= lo) & (points <= hi), axis=1)]
    res = float(params.resolution)
    for _ in range(8):
        keys = occupied_cells(points, res, params.min_points_per_cell)
        kl = kh = None
        if keep_out_W is not None:
            kl = np.floor(np.asarray(keep_out_W[0]) / res).astype(np.int64)
            kh = np.ceil(np.asarray(keep_out_W[1]) / res).astype(np.int64)
            keys = keys[~np.all((keys >= kl) & (keys < kh), axis=1)]
        table = _table_plane(keys, params)
        rest = keys if table is None else keys[~table[0]]
        lo, hi = merge_cells(rest)
        if table is not None:
            parts = [(table[1][0], table[1][1])] if kl is None else subtract_box(table[1][0], table[1][1], kl, kh)
            lo = np.vstack([np.array([p[0] for p in parts]).reshape(-1, 3), lo])
            hi = np.vstack([np.array([p[1] for p in parts]).reshape(-1, 3), hi])
        if len(lo) <= params.max_boxes:
            return lo * res, hi * res, res, box_cells(lo, hi)
        res *= 1.5
    raise H2AError(f"cannot bound the collision world to {params.max_boxes} boxes (last resolution {res:.3f} m)")


# ----------------------------------------------------------------------------------------------------
# The world
# ----------------------------------------------------------------------------------------------------


@dc.dataclass
class CollisionWorld:
    """A planning RobotDiagram (Panda + octree boxes) with its collision checker.

    ``q`` everywhere here is the arm's 7 joint values; :meth:`full_q` pads them with the held finger
    opening to the plant's 9 positions.
    """

    checker: SceneGraphCollisionChecker
    handles: object  # PandaHandles
    arm_q_indices: np.ndarray  # (7,)
    finger_q_indices: np.ndarray  # (2,)
    q_template: np.ndarray  # (nq,) plant positions with the fingers at the held opening
    box_lo: np.ndarray  # (B,3) world-frame box corners, m
    box_hi: np.ndarray  # (B,3)
    cell_keys: np.ndarray  # (K,3) the cells the boxes cover, at ``resolution``
    resolution: float
    params: CollisionWorldParams
    build_time_s: float
    #: The robot kind (:mod:`h2a_drake.robots.kinds`): "panda" (``handles`` PandaHandles, q (7,)) or "tiago"
    #: (TiagoHandles, q (11,): base x, y, yaw, torso, arm 1..7; ``arm_q_indices`` are those 11).
    kind: str = "panda"

    @property
    def dof(self) -> int:
        """Length of the planned configuration q."""
        return len(self.arm_q_indices)

    @property
    def robot_instances(self) -> tuple:
        """The robot's model instances in the planning plant (arm and hand; TIAGo also base and torso)."""
        if self.kind == "panda":
            return (self.handles.arm, self.handles.hand)
        return tuple(self.handles.instances)

    @property
    def plant_context(self):
        """The checker's implicit plant context (single-threaded use; every query sets its positions)."""
        return self.checker.plant_context()

    @property
    def diagram(self):
        return self.checker.model()

    @property
    def plant(self):
        return self.checker.model().plant()

    @property
    def num_boxes(self) -> int:
        return len(self.box_lo)

    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        p = self.plant
        return (p.GetPositionLowerLimits()[self.arm_q_indices], p.GetPositionUpperLimits()[self.arm_q_indices])

    def full_q(self, q_arm: np.ndarray) -> np.ndarray:
        """(...,7) arm values -> (...,nq) plant positions with the fingers held."""
        q_arm = np.asarray(q_arm, float)
        out = np.broadcast_to(self.q_template, q_arm.shape[:-1] + self.q_template.shape).copy()
        out[..., self.arm_q_indices] = q_arm
        return out

    def arm_q(self, q_full: np.ndarray) -> np.ndarray:
        return np.asarray(q_full)[..., self.arm_q_indices]

    def collision_free(self, q_arm: np.ndarray) -> np.ndarray | bool:
        """Drake's verdict (self + environment, with the params' padding) for (7,) or (N,7) configurations."""
        q_arm = np.asarray(q_arm, float)
        if q_arm.ndim == 1:
            return bool(self.checker.CheckConfigCollisionFree(self.full_q(q_arm)))
        return np.asarray(self.checker.CheckConfigsCollisionFree(list(self.full_q(q_arm)), parallelize=False), bool)

    def env_collision(self, q_arm: np.ndarray) -> bool:
        """True when some robot body touches the environment (self-collision ignored)."""
        from pydrake.planning import RobotCollisionType

        types = self.checker.ClassifyBodyCollisions(self.full_q(q_arm))
        env = (RobotCollisionType.kEnvironmentCollision, RobotCollisionType.kEnvironmentAndSelfCollision)
        return any(t in env for t in types)

    def clearance(self, q_arm: np.ndarray, influence: float = 0.1) -> float:
        """Smallest signed distance (m) between the robot and anything (self pairs included) within
        ``influence``; ``influence`` when nothing is closer."""
        c = self.checker.CalcRobotClearance(self.full_q(q_arm), influence)
        d = c.distances()
        return float(d.min()) if len(d) else float(influence)

    def collision_report(self, q_arm: np.ndarray) -> str:
        """A short text naming what a configuration collides with, e.g. ``'panda_link7 with the cloud'``, or
        ``'arm_3_link with torso_lift_link'`` for a collision of the robot with itself."""
        from pydrake.multibody.tree import BodyIndex
        from pydrake.planning import RobotCollisionType

        q = self.full_q(q_arm)
        types = self.checker.ClassifyBodyCollisions(q)
        plant = self.plant
        env = (RobotCollisionType.kEnvironmentCollision, RobotCollisionType.kEnvironmentAndSelfCollision)
        parts = [f"{plant.get_body(BodyIndex(i)).name()} with the cloud" for i, t in enumerate(types) if t in env]
        if any(t in (RobotCollisionType.kSelfCollision, RobotCollisionType.kEnvironmentAndSelfCollision)
               for t in types):
            c = self.checker.CalcRobotClearance(q, 0.0)  # the pairs in contact
            pairs = []
            for a, b, t, d in zip(c.robot_indices(), c.other_indices(), c.collision_types(), c.distances()):
                if t == RobotCollisionType.kSelfCollision and d <= 0.0:
                    pair = sorted((plant.get_body(a).name(), plant.get_body(b).name()))
                    if pair not in pairs:
                        pairs.append(pair)
            parts += [f"{a} with {b}" for a, b in pairs] or ["the robot with itself"]
        return "; ".join(parts) if parts else "no collision"


def build_collision_world(points: np.ndarray | None, params: CollisionWorldParams | None = None, *,
                          X_WBase: RigidTransform | None = None,
                          attached_points_E: np.ndarray | None = None,
                          exclude_points: list[np.ndarray] | None = None,
                          exclude_margin: float | None = None, robot: str = "panda") -> CollisionWorld:
    """Builds the planning world from a world-frame cloud.

    Args:
        points: (N,3) world-frame cloud (None or empty: free space).
        params: build parameters.
        X_WBase: the robot base pose (default identity): panda_link0, or TIAGo's tiago_base_origin (the floor
            under its moving base).
        attached_points_E: (M,3) cloud of a grasped tool in the TCP frame E; becomes boxes welded to the hand,
            filtered against the hand and fingers (object–object phases).
        exclude_points: clouds (tool, target) whose neighbourhood (``exclude_margin``, default 1.5 cells) is
            removed from the obstacles, where contact is intended.
        robot: the robot kind, "panda" or "tiago". TIAGo's base moves, so ``params.base_keep_out`` (the
            Panda's mount on the table) does not apply to it.
    """
    from h2a_drake.robots.kinds import check_kind
    from h2a_drake.robots.panda import add_panda, apply_srdf_collision_filters

    check_kind(robot)

    params = params or CollisionWorldParams()
    t0 = time.perf_counter()
    pts = np.zeros((0, 3)) if points is None else np.asarray(points, float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise H2AError(f"the cloud must be an (N,3) array, got shape {pts.shape}")
    if exclude_points:
        from scipy.spatial import cKDTree

        margin = 1.5 * params.resolution if exclude_margin is None else exclude_margin
        keep = np.ones(len(pts), bool)
        for ex in exclude_points:
            ex = np.asarray(ex, float).reshape(-1, 3)
            if len(ex) and len(pts):
                d, _ = cKDTree(ex).query(pts, distance_upper_bound=margin)
                keep &= ~np.isfinite(d)
        pts = pts[keep]
    X_WB = X_WBase if X_WBase is not None else RigidTransform()
    keep_out = None
    if params.base_keep_out is not None and robot == "panda":
        corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
        klo, khi = np.asarray(params.base_keep_out[0], float), np.asarray(params.base_keep_out[1], float)
        c_W = X_WB.multiply((klo + corners * (khi - klo)).T).T
        keep_out = (c_W.min(axis=0), c_W.max(axis=0))
    lo, hi, res, keys = cloud_to_boxes(pts, params, keep_out)

    builder = RobotDiagramBuilder(time_step=0.0)
    plant, scene_graph = builder.plant(), builder.scene_graph()
    if robot == "panda":
        handles = add_panda(plant, X_WB, with_hand=True)
        apply_srdf_collision_filters(plant, scene_graph, handles)
    else:
        from h2a_drake.robots.tiago import add_tiago

        handles = add_tiago(plant, scene_graph, X_WB, with_hand=True)
    world = plant.world_body()
    props = ProximityProperties()
    centres, sizes = 0.5 * (lo + hi), hi - lo
    for i in range(len(lo)):
        plant.RegisterCollisionGeometry(world, RigidTransform(centres[i]), Box(*sizes[i]), f"octree_box_{i}", props)
    if attached_points_E is not None and len(attached_points_E):
        _attach_tool(plant, scene_graph, handles, np.asarray(attached_points_E, float), params)
    plant.Finalize()
    diagram = builder.Build()
    instances = [handles.arm, handles.hand] if robot == "panda" else list(handles.instances)
    checker = SceneGraphCollisionChecker(
        model=diagram, robot_model_instances=instances, edge_step_size=params.edge_step,
        env_collision_padding=params.env_padding, self_collision_padding=params.self_padding,
        implicit_context_parallelism=False)
    plant = checker.model().plant()
    if robot == "panda":
        arm_idx = np.array([plant.GetJointByName(n, handles.arm).position_start() for n in handles.arm_joint_names])
    else:
        arm_idx = handles.q_indices(plant)
    finger_idx = np.array([plant.GetJointByName(n, handles.hand).position_start() for n in handles.finger_joint_names])
    q_template = np.zeros(plant.num_positions())
    q_template[finger_idx] = 0.5 * params.finger_width
    return CollisionWorld(checker=checker, handles=handles, arm_q_indices=arm_idx, finger_q_indices=finger_idx,
                          q_template=q_template, box_lo=lo, box_hi=hi, cell_keys=keys, resolution=res,
                          params=params, build_time_s=time.perf_counter() - t0, kind=robot)


def _attach_tool(plant, scene_graph, handles, points_E: np.ndarray, params: CollisionWorldParams) -> None:
    """Adds a body ``grasped_tool`` welded to the TCP frame E, carrying the tool cloud's merged boxes, and
    excludes its collisions with the hand and fingers (the hand body by the weld)."""
    from pydrake.multibody.tree import SpatialInertia

    tool = plant.AddRigidBody("grasped_tool", handles.hand, SpatialInertia.SolidSphereWithMass(0.1, 0.01))
    plant.WeldFrames(handles.ee_frame, tool.body_frame(), RigidTransform())
    keys = occupied_cells(points_E, params.resolution)
    lo, hi = merge_cells(keys)
    lo, hi = lo * params.resolution, hi * params.resolution
    for i in range(len(lo)):
        plant.RegisterCollisionGeometry(tool, RigidTransform(0.5 * (lo[i] + hi[i])), Box(*(hi[i] - lo[i])),
                                        f"attached_tool_{i}", ProximityProperties())
    tool_set = GeometrySet(plant.GetBodyFrameIdOrThrow(tool.index()))
    manager = scene_graph.collision_filter_manager()
    if plant.HasBodyNamed("panda_hand", handles.hand):
        names = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
    else:  # any other hand: every body of its instance (the tool body itself rides on it too)
        names = tuple(plant.get_body(b).name() for b in plant.GetBodyIndices(handles.hand) if b != tool.index())
    for n in names:
        f = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(n, handles.hand).index())
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(tool_set, GeometrySet(f)))


# ----------------------------------------------------------------------------------------------------
# Robot primitives (for the numpy checks)
# ----------------------------------------------------------------------------------------------------


@dc.dataclass
class RobotPrimitives:
    """The robot's proximity geometry as numpy primitives, attached to bodies.

    Capsules are the Panda's cylinders, each capped by two spheres of its radius in the source model, so the
    union of capsules, spheres and boxes equals the Drake geometry.
    """

    bodies: list  # Body objects, one per index used below
    cap_body: np.ndarray  # (C,) body index
    cap_a_B: np.ndarray  # (C,3) capsule end points in the body frame
    cap_b_B: np.ndarray
    cap_r: np.ndarray  # (C,)
    sph_body: np.ndarray  # (S,)
    sph_p_B: np.ndarray  # (S,3)
    sph_r: np.ndarray
    box_body: np.ndarray  # (X,)
    box_X_B: list  # RigidTransform per box
    box_half: np.ndarray  # (X,3)


def robot_primitives(world: CollisionWorld) -> RobotPrimitives:
    from pydrake.geometry import Cylinder, Sphere

    plant = world.plant
    inspector = world.diagram.scene_graph().model_inspector()
    # Robot geometry filtered against the world's boxes (panda_link0, welded to the world) is skipped.
    world_fid = plant.GetBodyFrameIdOrThrow(plant.world_body().index())
    world_gids = inspector.GetGeometries(world_fid, Role.kProximity)
    probe = world_gids[0] if world_gids else None
    bodies = []
    caps, sphs, boxes = [], [], []
    for inst in world.robot_instances:
        for bi in plant.GetBodyIndices(inst):
            body = plant.get_body(bi)
            fid = plant.GetBodyFrameIdIfExists(bi)
            if fid is None:
                continue
            gids = inspector.GetGeometries(fid, Role.kProximity)
            gids = [g for g in gids if not inspector.GetName(g).startswith("attached_tool")
                    and (probe is None or not inspector.CollisionFiltered(g, probe))]
            if not gids:
                continue
            j = len(bodies)
            bodies.append(body)
            for g in gids:
                shape = inspector.GetShape(g)
                X = inspector.GetPoseInFrame(g)
                if isinstance(shape, Sphere):
                    sphs.append((j, X.translation(), shape.radius()))
                elif isinstance(shape, Cylinder):
                    axis = X.rotation().matrix()[:, 2] * 0.5 * shape.length()
                    caps.append((j, X.translation() - axis, X.translation() + axis, shape.radius()))
                elif isinstance(shape, Box):
                    boxes.append((j, X, 0.5 * np.asarray(shape.size())))
                else:
                    raise H2AError(f"unsupported robot collision shape {type(shape).__name__} on {body.name()}")
    return RobotPrimitives(
        bodies=bodies,
        cap_body=np.array([c[0] for c in caps], int), cap_a_B=np.array([c[1] for c in caps]).reshape(-1, 3),
        cap_b_B=np.array([c[2] for c in caps]).reshape(-1, 3), cap_r=np.array([c[3] for c in caps]),
        sph_body=np.array([s[0] for s in sphs], int), sph_p_B=np.array([s[1] for s in sphs]).reshape(-1, 3),
        sph_r=np.array([s[2] for s in sphs]),
        box_body=np.array([b[0] for b in boxes], int), box_X_B=[b[1] for b in boxes],
        box_half=np.array([b[2] for b in boxes]).reshape(-1, 3))


def _point_aabb_dist2(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    d = np.maximum(np.maximum(lo - p, 0.0), p - hi)
    return np.einsum("...k,...k->...", d, d)


def _segment_aabb_dist2(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray, iters: int = 48) -> np.ndarray:
    """Squared distance between segments a–b and boxes [lo,hi] (broadcast), by ternary search on the
    convex function t -> dist(a + t(b-a), box)²."""
    t_lo = np.zeros(np.broadcast_shapes(a.shape[:-1], lo.shape[:-1]))
    t_hi = np.ones_like(t_lo)
    d = b - a
    for _ in range(iters):
        m1 = t_lo + (t_hi - t_lo) / 3.0
        m2 = t_hi - (t_hi - t_lo) / 3.0
        f1 = _point_aabb_dist2(a + m1[..., None] * d, lo, hi)
        f2 = _point_aabb_dist2(a + m2[..., None] * d, lo, hi)
        left = f1 <= f2
        t_hi = np.where(left, m2, t_hi)
        t_lo = np.where(left, t_lo, m1)
    t = 0.5 * (t_lo + t_hi)
    return _point_aabb_dist2(a + t[..., None] * d, lo, hi)


def _obb_aabb_overlap(c_box: np.ndarray, R: np.ndarray, e: np.ndarray, c_cells: np.ndarray, h: float) -> np.ndarray:
    """Separating-axis test of one oriented box (centre, rotation cols, half extents) against cubes of
    half edge h centred at c_cells (K,3); True where they overlap."""
    axes = [np.eye(3)[i] for i in range(3)] + [R[:, i] for i in range(3)]
    for i in range(3):
        for j in range(3):
            ax = np.cross(np.eye(3)[i], R[:, j])
            if np.linalg.norm(ax) > 1e-9:
                axes.append(ax / np.linalg.norm(ax))
    overlap = np.ones(len(c_cells), bool)
    t = c_box[None, :] - c_cells
    for ax in axes:
        r_cell = h * np.abs(ax).sum()
        r_box = np.sum(e * np.abs(R.T @ ax))
        overlap &= np.abs(t @ ax) <= r_cell + r_box
    return overlap


def brute_force_env_collision(world: CollisionWorld, prims: RobotPrimitives, q_arm: np.ndarray,
                              cell_keys: np.ndarray | None = None, resolution: float | None = None) -> bool:
    """Reference check: every occupied cell (default: the world's) against every robot primitive, exactly.

    True when some cell overlaps the robot. Meant for validation and benchmarks (no broad phase).
    """
    keys = world.cell_keys if cell_keys is None else cell_keys
    res = world.resolution if resolution is None else resolution
    if len(keys) == 0:
        return False
    plant = world.plant
    ctx = world.checker.UpdatePositions(world.full_q(q_arm))
    X_WB = [plant.EvalBodyPoseInWorld(ctx, b) for b in prims.bodies]
    R = np.array([X.rotation().matrix() for X in X_WB])
    p = np.array([X.translation() for X in X_WB])
    lo = keys * res
    hi = lo + res
    if len(prims.sph_r):
        c = np.einsum("sij,sj->si", R[prims.sph_body], prims.sph_p_B) + p[prims.sph_body]
        for ci, r in zip(c, prims.sph_r):
            near = np.all((lo <= ci + r) & (hi >= ci - r), axis=1)  # every cell's AABB vs the sphere's
            if near.any() and np.any(_point_aabb_dist2(ci, lo[near], hi[near]) <= r * r):
                return True
    if len(prims.cap_r):
        a = np.einsum("sij,sj->si", R[prims.cap_body], prims.cap_a_B) + p[prims.cap_body]
        b = np.einsum("sij,sj->si", R[prims.cap_body], prims.cap_b_B) + p[prims.cap_body]
        for ai, bi, r in zip(a, b, prims.cap_r):
            near = np.all((lo <= np.maximum(ai, bi) + r) & (hi >= np.minimum(ai, bi) - r), axis=1)
            if near.any() and np.any(_segment_aabb_dist2(ai, bi, lo[near], hi[near]) <= r * r):
                return True
    centres = lo + 0.5 * res
    for j, X_BG, e in zip(prims.box_body, prims.box_X_B, prims.box_half):
        X = X_WB[j].multiply(X_BG)
        if np.any(_obb_aabb_overlap(X.translation(), X.rotation().matrix(), e, centres, 0.5 * res)):
            return True
    return False
