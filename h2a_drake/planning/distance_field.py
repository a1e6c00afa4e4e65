"""A vectorised robot-spheres-vs-cloud clearance for scoring many particles (paper §4.2's soft terms).

The final trajectory is always verified by Drake's queries against the octree boxes
(:mod:`h2a_drake.planning.collision_world`); this module only ranks particles:

- :class:`DistanceField`: Euclidean distance transform of the occupied cells of a static cloud (scipy), looked
  up at the nearest cell centre;
- per-object fields (:class:`SceneClearance`) so that the objects a phase touches on purpose (the tool in
  the hand, the target) can be left out per query without rebuilding anything;
- :class:`RobotSpheres`: the robot's capsules, spheres and boxes as spheres attached to arm links, posed
  in batch with :class:`~h2a_drake.planning.kinematics.BatchedKinematics`.
"""

from __future__ import annotations

import dataclasses as dc

import numpy as np
from scipy.ndimage import distance_transform_edt

from h2a_drake.planning.kinematics import BatchedKinematics


@dc.dataclass
class DistanceField:
    """Distance (m) from any point to the nearest occupied cell of a cloud, on a regular grid."""

    origin: np.ndarray  # (3,) world position of cell (0,0,0)'s corner
    resolution: float
    dist: np.ndarray  # (nx,ny,nz) distance from each cell centre to the nearest occupied cell centre, m
    far: float  # value returned outside the grid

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
        if len(points):
            k = np.floor((points - lo) / resolution).astype(int)
            ok = np.all((k >= 0) & (k < shape), axis=1)
            occ[tuple(k[ok].T)] = True
        dist = distance_transform_edt(~occ, sampling=resolution) if occ.any() else np.full(shape, 1e3)
        return cls(lo, float(resolution), dist, float(margin))

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """(…,3) points -> (…,) distances to the cloud's cells (centre to centre, minus half a cell)."""
        p = np.asarray(p, float)
        k = np.floor((p - self.origin) / self.resolution).astype(int)
        shape = np.array(self.dist.shape)
        inside = np.all((k >= 0) & (k < shape), axis=-1)
        kc = np.clip(k, 0, shape - 1)
        d = self.dist[kc[..., 0], kc[..., 1], kc[..., 2]] - 0.5 * self.resolution
        return np.where(inside, d, np.maximum(d, self.far))


class SceneClearance:
    """Clearance to a scene cloud plus named object clouds, each object excludable per query."""

    def __init__(self, scene_points: np.ndarray, objects: dict[str, np.ndarray] | None = None,
                 resolution: float = 0.02):
        self.field = DistanceField.from_points(scene_points, resolution)
        #: One small field per object (grid = its bounding box + ``object_margin``; farther reads as that).
        self.objects = {k: DistanceField.from_points(v, resolution, margin=self.object_margin)
                        for k, v in (objects or {}).items() if len(v)}

    object_margin = 0.2

    def __call__(self, p: np.ndarray, exclude: tuple[str, ...] = ()) -> np.ndarray:
        p = np.asarray(p, float)
        d = self.field(p)
        for name, field in self.objects.items():
            if name not in exclude:
                d = np.minimum(d, field(p))
        return d


@dc.dataclass
class RobotSpheres:
    """Spheres covering the robot's proximity geometry, fixed on arm links (fingers held)."""

    link: np.ndarray  # (S,) arm link index 0..7 each sphere rides on
    p_L: np.ndarray  # (S,3) centre in that link's frame
    r: np.ndarray  # (S,)

    @classmethod
    def from_world(cls, world, kin: BatchedKinematics, skip_links: tuple[int, ...] | None = None) -> "RobotSpheres":
        """Spheres of every robot primitive except those on ``skip_links``. Default: the Panda's links 0 and 1
        (they stand on the base and only turn about the vertical axis: their clearance to the table is the
        same for every particle); TIAGo's links 0..2 (the floor origin and the x, y slides, which carry no
        geometry: its base_link rides on the yaw link 3 and moves, so it is kept)."""
        from h2a_drake.planning.collision_world import robot_primitives

        if skip_links is None:
            skip_links = (0, 1) if getattr(world, "kind", "panda") == "panda" else (0, 1, 2)

        prims = robot_primitives(world)
        names = [b.name() for b in prims.bodies]
        links, ps, rs = [], [], []

        def add(body_j, p_B, r):
            name = names[body_j]
            X_L = kin.body_X_L[name]
            if kin.body_link[name] in skip_links:
                return
            links.append(kin.body_link[name])
            ps.append(X_L[:3, :3] @ p_B + X_L[:3, 3])
            rs.append(r)

        for j, a, b, r in zip(prims.cap_body, prims.cap_a_B, prims.cap_b_B, prims.cap_r):
            n = max(2, int(np.ceil(np.linalg.norm(b - a) / (0.5 * r))) + 1)
            for s in np.linspace(0.0, 1.0, n):
                add(j, a + s * (b - a), r)
        for j, p, r in zip(prims.sph_body, prims.sph_p_B, prims.sph_r):
            add(j, p, r)
        for j, X_BG, e in zip(prims.box_body, prims.box_X_B, prims.box_half):
            add(j, X_BG.translation(), float(np.linalg.norm(e)))
        return cls(np.asarray(links), np.asarray(ps), np.asarray(rs))

    def centres(self, X_WL: np.ndarray) -> np.ndarray:
        """(N,n+1,4,4) link poses -> (N,S,3) sphere centres in W."""
        X = X_WL[:, self.link]  # (N,S,4,4)
        return np.einsum("nsij,sj->nsi", X[..., :3, :3], self.p_L) + X[..., :3, 3]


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
