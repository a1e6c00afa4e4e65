"""A vectorised robot-spheres-vs-cloud clearance for scoring many particles (paper §4.2's soft terms).

The final trajectory is always verified by Drake's queries against the octree boxes
(:mod:`h2a_drake.planning.collision_world`); this module only ranks particles:

- :class:`DistanceField`: Euclidean distance transform of the occupied cells of a static cloud (scipy), looked
  up at the nearest cell centre;
- per-object fields (:class:`SceneClearance`) so that the objects a phase touches on purpose (the tool in
  the hand, the target) can be left out per query without rebuilding anything;
- :class:`RobotSpheres`: the robot's capsules, spheres and boxes as spheres attached to arm links, posed
  in batch with :class:`~h2a_drake.planning.kinematics.BatchedKinematics` (a large box as a grid of
  spheres, :func:`box_spheres`).

Outside its grid a field reads the distance to its points' bounding box (at least its margin), a lower
bound of the true distance: a constant there would read a robot sphere larger than the margin (TIAGo's
torso) as touching every object cloud it is far from.
"""

from __future__ import annotations

import dataclasses as dc
import functools

import numpy as np
from scipy.ndimage import distance_transform_edt

from h2a_drake.planning.kinematics import BatchedKinematics


@dc.dataclass
class DistanceField:
    """Distance (m) from any point to the nearest occupied cell of a cloud, on a regular grid."""

    origin: np.ndarray  # (3,) world position of cell (0,0,0)'s corner
    resolution: float
    dist: np.ndarray  # (nx,ny,nz) distance from each cell centre to the nearest occupied cell centre, m
    far: float  # the margin the grid extends beyond the points (the least value outside it, as built)
    #: (2,3) bounding box of the points the field holds (None: no points; then ``far`` is read outside).
    #: Outside the grid a query reads its distance to this box: a lower bound of the distance to the points
    #: that grows with the distance, so that a sphere larger than ``far`` far from the cloud is not read as
    #: touching it.
    points_box: np.ndarray | None = None

    @classmethod
    def from_points(cls, points: np.ndarray, resolution: float = 0.02, margin: float = 0.3,
                    bounds: tuple | None = None) -> "DistanceField":
        points = np.asarray(points, float).reshape(-1, 3)
        if bounds is None:
            if len(points) == 0:
                return cls(np.zeros(3), resolution, np.full((1, 1, 1), 1e3), 1e3)
            lo, hi = points.min(axis=0) - margin, points.max(axis=0) + margin
        else:
            lo, hi = np.asarray(bounds[0], float), np.asarray(bounds[1], float)
        shape = np.maximum(1, np.ceil((hi - lo) / resolution).astype(int))
        occ = np.zeros(shape, bool)
        box = None
        if len(points):
            k = np.floor((points - lo) / resolution).astype(int)
            ok = np.all((k >= 0) & (k < shape), axis=1)
            occ[tuple(k[ok].T)] = True
            if ok.any():
                box = np.stack([points[ok].min(axis=0), points[ok].max(axis=0)])
        dist = distance_transform_edt(~occ, sampling=resolution) if occ.any() else np.full(shape, 1e3)
        return cls(lo, float(resolution), dist, float(margin), box)

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """(…,3) points -> (…,) distances to the cloud's cells (centre to centre, minus half a cell)."""
        p = np.asarray(p, float)
        k = np.floor((p - self.origin) / self.resolution).astype(np.intp)
        inside = np.ones(p.shape[:-1], bool)
        cells = []
        for i, n in enumerate(self.dist.shape):  # per axis: np.all over a last axis of 3 cost twice as much
            ki = k[..., i]
            inside &= (ki >= 0) & (ki < n)
            cells.append(np.clip(ki, 0, n - 1))
        d = self.dist[tuple(cells)] - 0.5 * self.resolution
        if self.points_box is None:
            return np.where(inside, d, np.maximum(d, self.far))
        # Outside: the larger of two lower bounds, the reading at p's projection onto the grid (the grid is
        # convex: every point in it is at least as far from p as from that projection) and the distance to
        # the points' box (at least ``far`` when the grid is that box grown by ``far``, as from_points builds).
        out = np.flatnonzero(~inside)  # computed there only: most queries of an object's small grid
        flat = np.atleast_1d(d).reshape(-1)  # d is this call's own array: a view, written in place
        if len(out):
            q = p.reshape(-1, 3)[out]
            gap = np.maximum(np.maximum(self.points_box[0] - q, q - self.points_box[1]), 0.0)
            flat[out] = np.maximum(flat[out], np.sqrt(np.einsum("...k,...k->...", gap, gap)))
        return flat.reshape(p.shape[:-1])


class SceneClearance:
    """Clearance to a scene cloud plus named object clouds, each object excludable per query."""

    def __init__(self, scene_points: np.ndarray, objects: dict[str, np.ndarray] | None = None,
                 resolution: float = 0.02):
        self.field = DistanceField.from_points(scene_points, resolution)
        #: One small field per object (grid = its bounding box + ``object_margin``; farther reads as that).
        self.objects = {k: DistanceField.from_points(v, resolution, margin=self.object_margin)
                        for k, v in (objects or {}).items() if len(v)}

    object_margin = 0.2

    def __call__(self, p: np.ndarray, exclude: tuple[str, ...] = (), moved: dict | None = None) -> np.ndarray:
        """Clearance at points p (N,K,3) or (K,3), leaving out the objects named in ``exclude``. ``moved``:
        {object: (N,4,4)} rigid motions that took an object's observed cloud to where an earlier segment left it
        (PrepareTable's bowl on the plate), one per row of p: that object is read where it now is (its field at
        each row's points taken back by its motion; distances are rigid invariants), not where it was seen."""
        p = np.asarray(p, float)
        d = self.field(p)
        for name, field in self.objects.items():
            if name in exclude:
                continue
            if moved and name in moved:
                T = np.asarray(moved[name], float)
                R, t = T[:, :3, :3], T[:, :3, 3]
                d = np.minimum(d, field(np.matmul(p - t[:, None], R)))  # rows R^T (p − t)
            else:
                d = np.minimum(d, field(p))
        return d


@dc.dataclass
class RobotSpheres:
    """Spheres covering the robot's proximity geometry, fixed on arm links (fingers held ``width`` apart; a
    finger's spheres move with the opening by ``open_L`` per metre of it, :meth:`centres`)."""

    link: np.ndarray  # (S,) arm link index 0..7 each sphere rides on
    p_L: np.ndarray  # (S,3) centre in that link's frame, the fingers ``width`` apart
    r: np.ndarray  # (S,)
    #: (S,3) how far each centre moves in its link's frame per metre the fingers open (0 off the fingers).
    open_L: np.ndarray | None = None
    width: float | None = None  # m: the finger opening ``p_L`` holds

    @classmethod
    def from_world(cls, world, kin: BatchedKinematics, skip_links: tuple[int, ...] | None = None) -> "RobotSpheres":
        """Spheres of every robot primitive except those on ``skip_links``. Default: the Panda's links 0 and 1
        (they stand on the base and only turn about the vertical axis: their clearance to the table is the
        same for every particle); TIAGo's links 0..2 (the floor origin and the x, y slides, which carry no
        geometry: its base_link rides on the yaw link 3 and moves, so it is kept).

        A capsule is a row of spheres of its radius (thin ones, below :attr:`min_capsule_radius`, fewer and
        larger); a box is one sphere when small, else a grid of them (:func:`box_spheres`). The union covers
        the geometry, so no contact of the robot with the cloud is missed (up to the field's 2 cm cells)."""
        from h2a_drake.planning.collision_world import robot_primitives

        if skip_links is None:
            skip_links = (0, 1) if getattr(world, "kind", "panda") == "panda" else (0, 1, 2)

        prims = robot_primitives(world)
        names = [b.name() for b in prims.bodies]
        links, ps, rs, opens = [], [], [], []
        # The same chain with the fingers shut: each finger body's pose in its link at width 0. The fingers
        # slide on prismatic joints, so a centre moves linearly with the opening between the two.
        width = float(world.params.finger_width)
        q_shut = np.asarray(world.q_template, float).copy()
        q_shut[world.finger_q_indices] = 0.0
        shut = batch_kinematics(dc.replace(world, q_template=q_shut)).body_X_L if width > 0 else kin.body_X_L

        def add(body_j, p_B, r):
            name = names[body_j]
            X_L = kin.body_X_L[name]
            if kin.body_link[name] in skip_links:
                return
            links.append(kin.body_link[name])
            p = X_L[:3, :3] @ p_B + X_L[:3, 3]
            ps.append(p)
            X_0 = shut[name]
            opens.append((p - (X_0[:3, :3] @ p_B + X_0[:3, 3])) / width if width > 0 else np.zeros(3))
            rs.append(r)

        for j, a, b, r in zip(prims.cap_body, prims.cap_a_B, prims.cap_b_B, prims.cap_r):
            L = np.linalg.norm(b - a)
            if r < cls.min_capsule_radius:
                # A thin capsule (TIAGo's 5 mm antennas): spheres of min_capsule_radius spaced so that they
                # cover it (a few, rather than one every 2.5 mm).
                rho = cls.min_capsule_radius
                n = max(2, int(np.ceil(L / (2.0 * np.sqrt(rho * rho - r * r)))) + 1)
                r = rho
            else:
                n = max(2, int(np.ceil(L / (0.5 * r))) + 1)
            for s in np.linspace(0.0, 1.0, n):
                add(j, a + s * (b - a), r)
        for j, p, r in zip(prims.sph_body, prims.sph_p_B, prims.sph_r):
            add(j, p, r)
        for j, X_BG, e in zip(prims.box_body, prims.box_X_B, prims.box_half):
            for p_B, r in box_spheres(X_BG, e, cls.box_cell_half):
                add(j, p_B, r)
        opens = np.asarray(opens).reshape(-1, 3)
        opens[np.abs(opens) < 1e-9] = 0.0  # bodies off the fingers: rounding only
        return cls(np.asarray(links), np.asarray(ps), np.asarray(rs), opens, width)

    #: Capsules thinner than this (m) are covered by spheres this large (the Panda has none: its thinnest,
    #: the fingers, are 1.5 cm).
    min_capsule_radius = 0.01
    #: Boxes are covered by a grid of cells of at most about this half extent (m) along each axis, one
    #: circumscribed sphere per cell (a box within it on every axis: one sphere, the Panda's finger pads).
    box_cell_half = 0.06

    def centres(self, X_WL: np.ndarray, width: np.ndarray | None = None) -> np.ndarray:
        """(N,n+1,4,4) link poses -> (N,S,3) sphere centres in W; ``width`` (N,): the fingers that far apart
        in each configuration (None: ``self.width``)."""
        c = np.empty((len(X_WL), len(self.r), 3))
        for link, idx in self._by_link:  # one (N,3,3) @ (3,k) per link: no (N,S,4,4) gather of the poses
            X = X_WL[:, link]
            c[:, idx] = np.swapaxes(X[:, :3, :3] @ self.p_L[idx].T, 1, 2) + X[:, None, :3, 3]
        if width is not None:
            if self.open_L is None:
                raise ValueError("these spheres do not know how the fingers open (built without open_L)")
            f = np.flatnonzero(np.any(self.open_L != 0.0, axis=1))
            dw = np.asarray(width, float).reshape(-1) - self.width  # (N,)
            X = X_WL[:, self.link[f]]  # (N,F,4,4): the few finger spheres
            c[:, f] += (X[..., :3, :3] @ self.open_L[f][:, :, None])[..., 0] * dw[:, None, None]
        return c

    @functools.cached_property
    def _by_link(self) -> list[tuple[int, np.ndarray]]:
        """[(link, indices of the spheres on it)]."""
        return [(int(k), np.flatnonzero(self.link == k)) for k in np.unique(self.link)]


def self_filter_model(robot: str = "panda", X_WBase=None,
                      finger_width: float | None = None) -> tuple[BatchedKinematics, RobotSpheres]:
    """The robot alone (a planning world without a cloud, its fingers ``finger_width`` apart; None: the
    planning default): its kinematics and the spheres of every link (none skipped), what a self-filter of
    the cameras' cloud needs at a measured configuration (``spheres.centres(kin.link_poses(q[None]))[0]``)."""
    from h2a_drake.planning.collision_world import CollisionWorldParams, build_collision_world

    wp = CollisionWorldParams() if finger_width is None else CollisionWorldParams(finger_width=finger_width)
    world = build_collision_world(None, wp, X_WBase=X_WBase, robot=robot)
    kin = batch_kinematics(world)
    return kin, RobotSpheres.from_world(world, kin, skip_links=())


def box_spheres(X_BG, half: np.ndarray, cell_half: float) -> list[tuple[np.ndarray, float]]:
    """Spheres (centre in the body frame B, radius) covering a box (pose X_BG, half extents ``half``).

    The box is cut into n_k = ceil(half_k / cell_half) equal cells along each of its axes and each cell gets
    its circumscribed sphere, so the union covers the box and reaches at most |cell half extents| beyond
    it; a box no larger than ``cell_half`` on any axis is one sphere, its own bounding sphere. (One bounding
    sphere per box overstates a long box badly: TIAGo's 0.28 x 0.34 x 0.47 m torso lift box reads as a
    0.32 m ball that touches a table 0.18 m in front of the box's face.)
    """
    half = np.asarray(half, float)
    n = np.maximum(1, np.ceil(half / cell_half - 1e-9).astype(int))
    if np.all(n == 1):
        return [(X_BG.translation(), float(np.linalg.norm(half)))]
    c = half / n
    r = float(np.linalg.norm(c))
    grids = [(-half[k] + c[k] * (2 * np.arange(n[k]) + 1)) for k in range(3)]
    local = np.stack(np.meshgrid(*grids, indexing="ij"), axis=-1).reshape(-1, 3)
    R, t = X_BG.rotation().matrix(), X_BG.translation()
    return [(R @ q + t, r) for q in local]


def batch_kinematics(world) -> BatchedKinematics:
    """BatchedKinematics of a collision world's planning plant (fingers at the world's held opening).

    The Panda: its 7 arm joints, the hand and panda_link8 riding on link 7. TIAGo: its 11-joint chain (base
    x, y, yaw, torso, arm 1..7), every other robot body (base_link, the head, the hand, ...) riding on its
    chain link, and the robot's ik_dls joint weights (:func:`h2a_drake.robots.kinds.ik_joint_weights`).
    """
    plant = world.plant
    if getattr(world, "kind", "panda") != "panda":
        from h2a_drake.robots.kinds import ik_joint_weights

        joints = world.handles.joints(plant)
        chain = {j.child_body().index() for j in joints} | {joints[0].parent_body().index()}
        extra = [plant.get_body(b) for m in world.robot_instances for b in plant.GetBodyIndices(m) if b not in chain]
        kin = BatchedKinematics.from_joints(plant, joints, world.handles.ee_frame, world.q_template, extra_bodies=extra)
        return dc.replace(kin, joint_weights=ik_joint_weights(world.kind))
    hand = world.handles.hand
    extra = [plant.get_body(b) for b in plant.GetBodyIndices(hand)]
    extra += [plant.GetBodyByName("panda_link8", world.handles.arm)] if plant.HasBodyNamed("panda_link8", world.handles.arm) else []
    return BatchedKinematics.from_plant(plant, world.handles.arm, world.handles.arm_joint_names, world.handles.ee_frame,
                                        world.q_template, extra_bodies=extra)
