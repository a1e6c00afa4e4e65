"""SYNTHETIC human demonstrations rendered with Drake's VTK renderer (``h2a make-demos``).

Everything written here is labelled synthetic: the MCAP metadata (``synthetic: "true"``), the file names
(``synthetic_<task>_<variant>_<seed>.mcap``) and the manifest.

Scene: a table, the task's tool and target objects from the catalogue (posed from the scenario and the
seed by ``task.sample_object_poses``; surfaces get a random print texture so that a feature tracker has
something to follow), and a crude hand (palm box, finger and thumb ellipsoids) with a forearm (capsule)
holding the tool from a side and occluding part of it. Poses are set kinematically in a plant context
(no physics) and rendered by :class:`pydrake.geometry.QueryObject`.

Motion: the tool starts lifted above its table placement and moves relative to the target along
minimum-jerk segments: an approach (varied direction, via a random waypoint), the interaction (pour:
tilt about the cup's lip to 90–130°; hang: slide the handle onto a branch and let it settle; place: lower
onto/into the target) and a short retreat (pour: un-tilt and withdraw; hang/place: the hand lets go and
withdraws). Small tremor (sinusoids of 3–9 Hz, sub-millimetre / sub-degree) is added. Camera pose varies
per demo; depth gets distance-dependent noise, random dropout and dropout at depth edges.

Outputs per demo: ``<stem>.mcap`` (recording), ``<stem>.prompt.json`` (the "user's prompt": first-frame
boxes of tool and target computed from the render's label image), ``<stem>.gt.npz`` (ground truth:
``X_WA`` (H,4,4), ``X_WB`` (4,4), ``X_BA`` (H,4,4), names, segment bounds), which extraction never reads.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from h2a_drake.errors import H2AError
from h2a_drake.io import save_npz_atomic, write_json_atomic
from h2a_drake.video.geometry import invert_transforms, make_transforms, so3_exp, so3_log

SKIN = (0.86, 0.66, 0.52)
SLEEVE = (0.25, 0.30, 0.42)
TABLE_RGB = (0.72, 0.60, 0.45)


#: The default :attr:`DemoParams.layout_offset`: demo layouts never coincide with an evaluated trial's.
DEMO_LAYOUT_OFFSET = 1_000_000


@dataclass(frozen=True)
class DemoParams:
    """Rendering and motion parameters of the synthetic demos.

    ``layout_offset``: demo seed k lays the objects out as a trial of seed k + layout_offset would (the task's
    ``sample_object_poses``), so that no demo shares its layout with an evaluated trial (seeds 0 … 10⁶−1).
    Before session 7 it was 0: demo k and trial k had the same layout, and the shipped PourInBowl and
    PrepareTable priors were trained on such demos (their configs say ``--layout-offset 0``).
    """

    n_frames: int = 150
    fps: float = 30.0
    width: int = 640
    height: int = 480
    focal: float = 615.0
    depth_sigma0_m: float = 0.0008  # depth noise sigma = sigma0 + sigma2 * z^2
    depth_sigma2: float = 0.0012
    dropout: float = 0.01  # fraction of pixels without depth
    edge_dropout: float = 0.5  # probability of dropping a pixel at a depth edge (> 3 cm jump)
    tremor_m: float = 0.0007
    tremor_deg: float = 0.3
    rgb_noise: float = 2.0
    camera_distance: tuple[float, float] = (0.55, 0.75)
    camera_elevation_deg: tuple[float, float] = (25.0, 45.0)
    layout_offset: int = DEMO_LAYOUT_OFFSET


@dataclass
class DemoMotion:
    """A tool motion: X_WA (H,4,4), hand pose X_WH (H,4,4), segment start frames by name."""

    X_WA: np.ndarray
    X_WH: np.ndarray
    segments: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------------ motion


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk time scaling s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 on [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def _rot(axis, angle) -> np.ndarray:
    a = np.asarray(axis, float)
    return so3_exp(a / np.linalg.norm(a) * angle)


def _pose(R, p) -> np.ndarray:
    return make_transforms(np.asarray(R, float), np.asarray(p, float))


def interpolate_keyframes(keys: list[np.ndarray], durations: np.ndarray, pivots: list[np.ndarray], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk interpolation of poses ``keys`` (K of (4,4)) over segments of relative ``durations``
    (K-1,), sampled at ``n`` frames. In segment k the tool point ``pivots[k]`` (3,) moves on a straight
    line and the rotation follows the geodesic (so a tilt about a lip keeps the lip on a line).

    Returns X (n, 4, 4) and the segment index of each frame (n,)."""
    durations = np.asarray(durations, float)
    bounds = np.concatenate([[0.0], np.cumsum(durations)]) / durations.sum()
    t = np.linspace(0.0, 1.0, n)
    seg = np.clip(np.searchsorted(bounds, t, side="right") - 1, 0, len(durations) - 1)
    tau = (t - bounds[seg]) / (bounds[seg + 1] - bounds[seg])
    s = min_jerk(tau)
    K = np.stack(keys)
    Ra, Rb = K[seg, :3, :3], K[seg + 1, :3, :3]
    c = np.stack(pivots)[seg]  # (n, 3) pivot in the tool frame
    pa = np.einsum("nij,nj->ni", Ra, c) + K[seg, :3, 3]
    pb = np.einsum("nij,nj->ni", Rb, c) + K[seg + 1, :3, 3]
    w = so3_log(np.swapaxes(Ra, -1, -2) @ Rb)
    R = Ra @ so3_exp(w * s[:, None])
    p = pa + (pb - pa) * s[:, None]
    return _pose(R, p - np.einsum("nij,nj->ni", R, c)), seg


def tremor(n: int, fps: float, rng: np.random.Generator, amp_m: float, amp_deg: float) -> np.ndarray:
    """(n, 4, 4) small smooth perturbations: three sinusoids of 3–9 Hz per axis."""
    t = np.arange(n)[:, None, None] / fps

    def wave(amp):
        f = rng.uniform(3.0, 9.0, (1, 3, 3))
        ph = rng.uniform(0, 2 * np.pi, (1, 3, 3))
        a = rng.uniform(0.3, 1.0, (1, 3, 3)) * amp / 2.0
        return np.sum(a * np.sin(2 * np.pi * f * t + ph), axis=1)

    return _pose(so3_exp(np.radians(wave(amp_deg))), wave(amp_m))


def _upright(yaw: float, p) -> np.ndarray:
    return _pose(_rot([0, 0, 1], yaw), p)


#: The gap (m) between a branch and the top of the handle's hole where the hand holds the mug before letting go.
HANG_CLEARANCE = 0.0025


def handle_rest_point(mug, branch_radius: float, d_M, clearance: float = HANG_CLEARANCE) -> np.ndarray:
    """Where a branch's axis (direction ``d_M`` in the mug's frame) runs through a mug's handle when the mug
    is hung on it, in the mug's frame: halfway across the hole between the mug's body and the inside of the
    half ring, ``clearance`` below the ring's collision capsules there (as the privileged solver lets go).
    Before session 7 the demos put the branch above the ring's centre, which sits 2 mm inside the body: the
    branch ran 6.5 mm into the mug's wall at the top of the ring, and the priors learnt that."""
    from h2a_drake.solvers.privileged_hang_mug_tree import hole_middle_x, release_height

    x = hole_middle_x(mug)
    if x - branch_radius <= mug.outer_radius:
        raise ValueError(f"a branch of radius {branch_radius} m does not fit through the handle of {mug.name}")
    return np.array([x, 0.0, release_height(mug, x, np.asarray(d_M, float), branch_radius, clearance)])


def motion_for(kind: str, tool, target, X_WA_table: np.ndarray, X_WB: np.ndarray, n: int, rng: np.random.Generator,
               fps: float = 30.0, tremor_m: float = 0.0007, tremor_deg: float = 0.3) -> DemoMotion:
    """A human-like tool motion for interaction ``kind`` (pour | hang | place).

    ``tool``/``target`` are :class:`ObjectInfo`; the tool starts 6–12 cm above ``X_WA_table``; ``X_WB`` is
    the static target pose. The hand holds the tool at a side (grasp ``X_AH``), except where it lets go."""
    pB = X_WB[:3, 3]
    p_start = X_WA_table[:3, 3] + [0.0, 0.0, rng.uniform(0.06, 0.12)]
    yaw_table = np.arctan2(X_WA_table[1, 0], X_WA_table[0, 0])
    h_tool = tool.aabb_max[2]
    r_tool = max(abs(tool.aabb_min[0]), abs(tool.aabb_min[1]), tool.aabb_max[0], tool.aabb_max[1])
    com = np.array([0.0, 0.0, 0.5 * h_tool])
    to_B = pB[:2] - p_start[:2]
    az = np.arctan2(to_B[1], to_B[0])  # direction from the tool towards the target
    keys, pivots, dur, names = [], [], [], []
    release = None  # segment index after which the hand lets go
    if kind == "pour":
        r_b = target.outer_radius or 0.08
        rim = target.rim_height or target.aabb_max[2]
        app_az = az + np.pi + rng.uniform(-0.5, 0.5)  # the cup ends on the near side of the bowl
        u = np.array([np.cos(app_az), np.sin(app_az), 0.0])  # from bowl centre towards the cup
        tilt = np.radians(rng.uniform(90.0, 130.0))
        yaw_p = app_az + np.pi  # the cup's +x faces the bowl; its lip there is the tilt pivot
        lip = np.array([tool.outer_radius or r_tool, 0.0, h_tool])
        p_pre = pB + u * (0.35 * r_b + r_tool) + [0.0, 0.0, rim + rng.uniform(0.03, 0.06)]
        K_pre = _upright(yaw_p, p_pre)
        yaw0 = yaw_p + rng.uniform(-0.4, 0.4)  # as grasped: the wrist turns little on the way
        mid = 0.5 * (p_start + p_pre) + [0, 0, rng.uniform(0.03, 0.10)] + np.r_[rng.uniform(-0.06, 0.06, 2), 0]
        K_mid = _upright(0.5 * (yaw0 + yaw_p) + rng.uniform(-0.3, 0.3), mid)
        axis = np.cross([0.0, 0.0, 1.0], -u)  # tilt the mouth towards the bowl (about the lip)
        R_t = _rot(axis, tilt)
        lip_W = K_pre[:3, :3] @ lip + K_pre[:3, 3]
        X_tilt = _pose(R_t @ K_pre[:3, :3], lip_W - R_t @ K_pre[:3, :3] @ lip + [0, 0, rng.uniform(-0.01, 0.01)])
        K_hold = X_tilt.copy()
        K_hold[:3, 3] += rng.normal(0.0, 0.004, 3)
        R_back = _rot(axis, -tilt * rng.uniform(0.6, 0.8))
        K_ret = _pose(R_back @ K_hold[:3, :3], K_hold[:3, 3] + u * rng.uniform(0.03, 0.06) + [0, 0, rng.uniform(0.02, 0.05)])
        keys += [K_mid, K_pre, X_tilt, K_hold, K_ret]
        pivots += [com, com, lip, com, lip]
        dur += [rng.uniform(0.8, 1.4), rng.uniform(0.6, 1.0), rng.uniform(0.7, 1.2), rng.uniform(0.3, 0.6),
                rng.uniform(0.5, 0.9)]
        names = ["approach", "approach_2", "pour", "hold", "retreat"]
    elif kind == "hang":
        branch = target.branches[int(rng.integers(len(target.branches)))]
        d_B = np.asarray(branch.direction)
        R_WB = X_WB[:3, :3]
        d = R_WB @ d_B
        dh = d.copy()
        dh[2] = 0.0
        dh /= np.linalg.norm(dh)
        # mug +y (handle axis) along the branch's horizontal direction, handle (+x) under the branch
        yaw = np.arctan2(dh[1], dh[0]) - np.pi / 2
        R = _rot([0, 0, 1], yaw)
        hc = np.asarray(tool.handle_center)
        s_on = rng.uniform(0.55, 0.7) * branch.length
        p_branch = X_WB[:3, :3] @ (np.asarray(branch.root) + s_on * d_B) + X_WB[:3, 3]
        q_rest = handle_rest_point(tool, branch.radius, R.T @ d, HANG_CLEARANCE)
        p_final = p_branch - R @ q_rest
        K_final = _pose(R, p_final)
        yaw0 = yaw + rng.uniform(-0.4, 0.4)
        off = (branch.length - s_on + rng.uniform(0.03, 0.05))
        K_pre = _pose(R, p_final + d * off + [0, 0, 0.01])
        K_out = _pose(R, K_pre[:3, 3] + dh * rng.uniform(0.04, 0.08) + [0, 0, rng.uniform(-0.02, 0.03)])
        mid = 0.5 * (p_start + K_out[:3, 3]) + [0, 0, rng.uniform(0.02, 0.08)]
        K_mid = _upright(0.5 * (yaw0 + yaw) + rng.uniform(-0.3, 0.3), mid)
        K_settle = _pose(_rot(R[:, 1], rng.uniform(-0.05, 0.05)) @ R, p_final - [0, 0, HANG_CLEARANCE])
        keys += [K_mid, K_out, K_pre, K_final, K_settle, K_settle]
        pivots += [com, com, hc, hc, hc, hc]
        dur += [rng.uniform(0.7, 1.2), rng.uniform(0.5, 0.8), rng.uniform(0.4, 0.7), rng.uniform(0.6, 1.0),
                rng.uniform(0.2, 0.4), rng.uniform(0.5, 0.8)]
        names = ["approach", "approach_2", "align", "hang", "settle", "retreat"]
        release = 4
    elif kind == "place":
        z_top = target.height if target.kind == "plate" else (target.bottom_thickness or 0.0)
        p_final = pB + [0.0, 0.0, z_top + 0.001] + np.r_[rng.normal(0.0, 0.004, 2), 0.0]
        yaw = yaw_table + rng.uniform(-0.6, 0.6)
        yaw0 = yaw + rng.uniform(-0.4, 0.4)
        K_final = _upright(yaw, p_final)
        K_above = _upright(yaw, p_final + [0.0, 0.0, target.aabb_max[2] + rng.uniform(0.06, 0.10)])
        mid = 0.5 * (p_start + K_above[:3, 3]) + [0, 0, rng.uniform(0.02, 0.08)] + np.r_[rng.uniform(-0.05, 0.05, 2), 0]
        K_mid = _upright(0.5 * (yaw0 + yaw), mid)
        keys += [K_mid, K_above, K_final, K_final]
        pivots += [com, com, com, com]
        dur += [rng.uniform(0.8, 1.3), rng.uniform(0.6, 1.0), rng.uniform(0.7, 1.1), rng.uniform(0.5, 0.8)]
        names = ["approach", "approach_2", "place", "retreat"]
        release = 3
    else:
        raise H2AError(f"unknown demo interaction {kind!r} (pour | hang | place)")
    keys = [_upright(yaw0, p_start)] + keys
    X_WA, seg = interpolate_keyframes(keys, np.asarray(dur), pivots, n)
    X_WA = _tremor_until(X_WA, seg, release, n, fps, rng, tremor_m, tremor_deg)
    segments = {name: int(np.argmax(seg == k)) for k, name in enumerate(names)}
    if release is not None:
        segments["release"] = segments[names[release]]
    return DemoMotion(X_WA=X_WA, X_WH=np.zeros_like(X_WA), segments=segments)


def _tremor_until(X_WA, seg, release, n, fps, rng, amp_m, amp_deg) -> np.ndarray:
    """Tremor while held; once released (segment ``release`` onwards) the tool is still."""
    T = tremor(n, fps, rng, amp_m, amp_deg)
    X = X_WA @ T
    if release is not None:
        held = seg < release
        last = int(np.flatnonzero(held)[-1]) if held.any() else 0
        X[~held] = X_WA[~held] @ T[last]  # keeps the last tremor offset: no jump at the release
    return X


def hand_poses(motion: DemoMotion, X_AH: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Hand pose per frame: rigid grasp X_WA X_AH while held; after ``release`` the hand withdraws along
    its outward direction (minimum jerk, 12–18 cm and up 5 cm)."""
    X_WH = motion.X_WA @ X_AH
    r = motion.segments.get("release")
    if r is not None:
        n = X_WH.shape[0]
        k = np.arange(n)
        tau = np.clip((k - r) / max(n - 1 - r, 1), 0, 1)
        s = min_jerk(tau)
        X0 = X_WH[r]
        out = X0[:3, :3] @ np.array([0.0, 0.0, -1.0])  # hand frame: +z points into the tool
        shift = out * rng.uniform(0.12, 0.18) + [0, 0, 0.05]
        X_WH[r:] = X0
        X_WH[r:, :3, 3] = X0[:3, 3] + s[r:, None] * shift
    return X_WH


def grasp_side(kind: str, motion: DemoMotion, X_WC: np.ndarray, rng: np.random.Generator) -> float:
    """Azimuth (tool frame) of the grasp: on the side facing away from the camera, so that the hand and
    forearm occlude the tool partly (fingers wrap round its visible face) but not wholly. For pouring it
    is lateral (±90° from the lip), so the forearm stays level while the wrist turns, as people pour."""
    key = [v for k, v in motion.segments.items() if k in ("pour", "hang", "place")]
    t = key[0] if key else 0
    X = motion.X_WA[t]
    c_A = X[:3, :3].T @ (X_WC[:3, 3] - X[:3, 3])
    away = np.arctan2(-c_A[1], -c_A[0])
    if kind == "pour":
        return (np.pi / 2 if np.sin(away) > 0 else -np.pi / 2) + rng.uniform(-0.3, 0.3)
    side = away + rng.uniform(-0.6, 0.6)
    if kind == "hang":  # keep clear of the handle (+x)
        wrapped = np.arctan2(np.sin(side), np.cos(side))
        if abs(wrapped) < np.radians(100):
            side = np.sign(wrapped or 1.0) * np.radians(100)
    return float(side)


def grasp_pose(tool, side_angle: float) -> np.ndarray:
    """X_AH: hand frame H on the tool's side at azimuth ``side_angle`` (tool frame), 55 % of its height;
    H's +z points horizontally into the tool, +x up."""
    r = max(abs(tool.aabb_min[0]), abs(tool.aabb_min[1]), tool.aabb_max[0], tool.aabb_max[1])
    if tool.kind in ("container", "bowl", "mug"):
        r = tool.outer_radius or r
    h = tool.aabb_max[2]
    n_out = np.array([np.cos(side_angle), np.sin(side_angle), 0.0])
    z = -n_out
    x = np.array([0.0, 0.0, 1.0])
    y = np.cross(z, x)
    return _pose(np.column_stack([x, y, z]), n_out * (r + 0.002) + [0, 0, 0.55 * min(h, 0.12)])


# ------------------------------------------------------------------------------------------- scene


def _texture(path: Path, rgb, rng: np.random.Generator, size: int = 256) -> None:
    """A random 'print' texture around the base colour: multi-scale blobs plus dark and light dots, coarse
    enough (dots of a few image pixels at ~0.6 m) not to alias when rendered."""
    import cv2

    img = np.zeros((size, size), np.float32)
    for cells, w in ((4, 0.5), (10, 0.35), (24, 0.25)):
        noise = rng.standard_normal((cells, cells)).astype(np.float32)
        img += w * cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
    img = np.tanh(img)
    n_dots = 260
    xy = rng.integers(0, size, (n_dots, 2))
    rad = rng.integers(3, 8, n_dots)
    val = rng.choice([-1.0, 1.0], n_dots)
    dots = np.zeros((size, size), np.float32)
    for (x, y), r, v in zip(xy, rad, val):  # texture generation only (a few hundred dots), not per pixel
        cv2.circle(dots, (int(x), int(y)), int(r), float(v), -1)
    img = 0.35 * img + 0.45 * dots
    base = np.asarray(rgb, np.float32)[None, None]
    col = np.clip(base * (1.0 + img[..., None]) + 0.15 * np.maximum(img[..., None], 0), 0, 1)
    cv2.imwrite(str(path), (col[..., ::-1] * 255).astype(np.uint8))


def write_textured_obj(folder: Path, name: str, mesh, rgb, rng: np.random.Generator) -> Path:
    """OBJ with cylindrical UVs, per-vertex normals and a random print texture (map_Kd)."""
    v = np.asarray(mesh.vertices, float)
    f = np.asarray(mesh.faces, int)
    vn = np.asarray(mesh.vertex_normals, float)
    c = 0.5 * (v.min(0) + v.max(0))
    u = (np.arctan2(v[:, 1] - c[1], v[:, 0] - c[0]) / (2 * np.pi)) % 1.0
    h = max(v[:, 2].max() - v[:, 2].min(), 1e-6)
    w = (v[:, 2] - v[:, 2].min()) / h
    # break the seam: faces spanning the wrap get their u shifted by one (texture repeats)
    vt = np.column_stack([u, w])
    fu = u[f]
    wrap = (fu.max(1) - fu.min(1)) > 0.5
    extra = f[wrap]
    vt_extra = vt[extra].copy()
    vt_extra[..., 0] = np.where(vt_extra[..., 0] < 0.5, vt_extra[..., 0] + 1.0, vt_extra[..., 0])
    vt_all = np.concatenate([vt, vt_extra.reshape(-1, 2)])
    ft = f.copy()
    ft[wrap] = len(vt) + np.arange(3 * wrap.sum()).reshape(-1, 3)
    tex = folder / f"{name}.png"
    _texture(tex, rgb, rng)
    (folder / f"{name}.mtl").write_text(f"newmtl {name}\nKa 1 1 1\nKd 1 1 1\nKs 0.1 0.1 0.1\nmap_Kd {name}.png\n")
    lines = [f"mtllib {name}.mtl", f"usemtl {name}"]
    lines += [f"v {a:.6f} {b:.6f} {z:.6f}" for a, b, z in v]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in vt_all]
    lines += [f"vn {a:.6f} {b:.6f} {z:.6f}" for a, b, z in vn]
    fi = f + 1
    ti = ft + 1
    lines += [f"f {a}/{ta}/{a} {b}/{tb}/{b} {cc}/{tc}/{cc}" for (a, b, cc), (ta, tb, tc) in zip(fi, ti)]
    path = folder / f"{name}.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


class DemoScene:
    """A kinematic render scene: table, tool, target, hand + forearm. Bodies are free; :meth:`render`
    sets their poses in a plant context and renders colour, depth and label images."""

    def __init__(self, tool_model: str, target_model: str, workdir: Path, params: DemoParams, seed: int = 0,
                 extra: dict | None = None):
        from pydrake.geometry import (
            Box, Capsule, ClippingRange, ColorRenderCamera, DepthRange, DepthRenderCamera, Ellipsoid,
            MakeRenderEngineVtk, Mesh, RenderCameraCore, RenderEngineVtkParams,
        )
        from pydrake.math import RigidTransform, RotationMatrix
        from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
        from pydrake.multibody.tree import SpatialInertia
        from pydrake.systems.framework import DiagramBuilder
        from pydrake.systems.sensors import CameraInfo

        from h2a_drake.assets.objects import object_info, object_mesh

        self.params = params
        rng = np.random.default_rng(seed)
        builder = DiagramBuilder()
        plant, sg = AddMultibodyPlantSceneGraph(builder, 0.0)
        sg.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams(backend="")))
        self.labels = {}
        self._add(plant, plant.world_body(), RigidTransform([0.45, 0.0, -0.025]), Box(1.6, 1.6, 0.05), "table",
                  TABLE_RGB)
        inertia = SpatialInertia.SolidSphereWithMass(0.1, 0.01)
        self.bodies = {}
        for role, model in (("tool", tool_model), ("target", target_model)) + tuple((extra or {}).items()):
            body = plant.AddRigidBody(role, inertia)
            obj = write_textured_obj(workdir, f"{role}_{model}", object_mesh(model), object_info(model).rgb, rng)
            self._add(plant, body, RigidTransform(), Mesh(str(obj)), role, None)
            self.bodies[role] = body
        hand = plant.AddRigidBody("hand", inertia)
        # hand frame H: +z into the tool, +x up; the palm's inner face at z = 0 (the tool surface)
        self._add(plant, hand, RigidTransform([0.0, 0.0, -0.012]), Box(0.085, 0.075, 0.024), "palm", SKIN)
        for k in range(4):  # fingers wrap around one side of the tool
            X = RigidTransform(RotationMatrix.MakeXRotation(0.9), [0.028 - 0.019 * k, -0.042, 0.016])
            self._add(plant, hand, X, Ellipsoid(0.0095, 0.035, 0.011), f"finger{k}", SKIN)
        self._add(plant, hand, RigidTransform(RotationMatrix.MakeXRotation(-0.8), [0.01, 0.045, 0.012]),
                  Ellipsoid(0.011, 0.03, 0.012), "thumb", SKIN)
        a = np.array([-0.30, 0.0, -0.95])  # forearm axis: out of the palm and a little down
        X_fore = RigidTransform(RotationMatrix.MakeYRotation(np.arctan2(a[0], a[2])), a * 0.15 + [0.0, 0.0, -0.02])
        self._add(plant, hand, X_fore, Capsule(0.032, 0.22), "forearm", SLEEVE)
        self.bodies["hand"] = hand
        plant.Finalize()
        self.plant, self.sg = plant, sg
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self.plant_context = plant.GetMyContextFromRoot(self.context)
        self.sg_context = sg.GetMyContextFromRoot(self.context)
        w, h, fx = params.width, params.height, params.focal
        info = CameraInfo(width=w, height=h, focal_x=fx, focal_y=fx, center_x=(w - 1) / 2.0, center_y=(h - 1) / 2.0)
        core = RenderCameraCore("vtk", info, ClippingRange(0.01, 10.0), RigidTransform())
        self.color_camera = ColorRenderCamera(core, False)
        self.depth_camera = DepthRenderCamera(core, DepthRange(0.1, 4.0))
        # K in the pixel-index convention (pixel i's centre at u = i): Drake's principal point is in a
        # convention where pixel i spans [i, i + 1], hence the half-pixel shift.
        self.K = np.array([[fx, 0.0, (w - 1) / 2.0 - 0.5], [0.0, fx, (h - 1) / 2.0 - 0.5], [0.0, 0.0, 1.0]])
        self.world_frame = sg.world_frame_id() if hasattr(sg, "world_frame_id") else None
    def _add(self, plant, body, X, shape, name: str, rgb) -> None:
        """Registers a visual geometry with illustration and perception roles; the perception label is
        one per body (``self.labels[body name]``); ``rgb=None`` keeps a mesh's own (textured) material."""
        from pydrake.geometry import GeometryInstance, IllustrationProperties, PerceptionProperties, RenderLabel, Rgba

        label = self.labels.setdefault(body.name(), len(self.labels) + 1)
        gi = GeometryInstance(X, shape, f"{body.name()}_{name}")
        ill, per = IllustrationProperties(), PerceptionProperties()
        if rgb is not None:
            ill.AddProperty("phong", "diffuse", Rgba(*rgb, 1.0))
            per.AddProperty("phong", "diffuse", Rgba(*rgb, 1.0))
        per.AddProperty("label", "id", RenderLabel(label))
        gi.set_illustration_properties(ill)
        gi.set_perception_properties(per)
        plant.RegisterVisualGeometry(body, gi)

    def render(self, poses: dict[str, np.ndarray], X_WC: np.ndarray, with_label: bool = True):
        """rgb (H,W,3) uint8, depth (H,W) float32 metres (inf where nothing), label (H,W) int32 (None
        unless ``with_label``)."""
        from pydrake.geometry import SceneGraph
        from pydrake.math import RigidTransform

        for role, X in poses.items():
            self.plant.SetFreeBodyPose(self.plant_context, self.bodies[role], RigidTransform(np.asarray(X)))
        query = self.sg.get_query_output_port().Eval(self.sg_context)
        world = self.sg.world_frame_id() if hasattr(self.sg, "world_frame_id") else SceneGraph.world_frame_id()
        X = RigidTransform(np.asarray(X_WC))
        rgb = np.array(query.RenderColorImage(self.color_camera, world, X).data, copy=True)[..., :3]
        depth = np.array(query.RenderDepthImage(self.depth_camera, world, X).data, copy=True)[..., 0]
        label = (np.array(query.RenderLabelImage(self.color_camera, world, X).data, copy=True)[..., 0]
                 if with_label else None)
        return rgb, depth, label

    def mask(self, label: np.ndarray, role: str) -> np.ndarray:
        return label == self.labels[role]


# -------------------------------------------------------------------------------------------- demos


def interaction_kind(task_name: str, target_kind: str) -> str:
    if task_name == "pour_in_bowl":
        return "pour"
    if target_kind == "mug_tree":
        return "hang"
    return "place"


def tool_target_names(task, phase: str | None = None) -> tuple[str, str]:
    """(tool, target) scenario object names of the task's object–object phase (the first, or ``phase``)."""
    from h2a_drake.tasks.base import PhaseType

    phases = [p for p in task.skeleton if p.type == PhaseType.OBJECT_OBJECT and len(p.objects) == 2]
    if phase is not None:
        phases = [p for p in phases if p.name == phase]
    if not phases:
        raise H2AError(f"task {task.name}: no object-object phase" + (f" named {phase!r}" if phase else ""))
    return phases[0].objects[0], phases[0].objects[1].split(".")[0]


def _camera_candidates(rng, centre, axis_xy, params: DemoParams, min_distance: float = 0.0):
    from h2a_drake.station import look_at

    perp = np.arctan2(axis_xy[1], axis_xy[0]) + np.pi / 2 * rng.choice([-1.0, 1.0])
    az = perp + rng.uniform(-0.6, 0.6)
    el = np.radians(rng.uniform(*params.camera_elevation_deg))
    lo, hi = params.camera_distance
    dist = rng.uniform(lo, hi) + max(0.0, min_distance - lo)
    eye = centre + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    return look_at(eye, centre + rng.normal(0, 0.02, 3)).GetAsMatrix4()


def target_extent_points(target, X_WB: np.ndarray) -> np.ndarray:
    """(8, 3) world corners of the target's visual bounding box: a demo camera must see all of them. Before
    session 8 the camera had to see only the target's origin (the foot of a mug tree), so the top of a tree
    could leave the image."""
    lo, hi = np.asarray(target.aabb_min, float), np.asarray(target.aabb_max, float)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    return corners @ X_WB[:3, :3].T + X_WB[:3, 3]


#: A target taller than this (m) sets a minimum camera distance (:func:`fitting_distance`); smaller ones keep
#: the sampled distance, so the demos of the bowls and cups are drawn as before.
TALL_TARGET_M = 0.25


def fitting_distance(K: np.ndarray, width: int, height: int, points_W: np.ndarray, margin_px: float) -> float:
    """The camera distance (m) at which a sphere round ``points_W`` fits the image's smaller half-angle less
    ``margin_px``: demo cameras of tall targets stand back at least this far."""
    c = points_W.mean(0)
    r = float(np.max(np.linalg.norm(points_W - c, axis=1)))
    half = min((0.5 * width - margin_px) / K[0, 0], (0.5 * height - margin_px) / K[1, 1])
    return r * np.sqrt(1.0 + 1.0 / half ** 2)


def _project(K, X_WC, p_W):
    p_C = (p_W - X_WC[:3, 3]) @ X_WC[:3, :3]
    return (p_C[:, :2] / p_C[:, 2:3]) * [K[0, 0], K[1, 1]] + K[:2, 2], p_C[:, 2]


def add_depth_noise(depth: np.ndarray, rng: np.random.Generator, params: DemoParams) -> np.ndarray:
    """Rendered depth (inf where empty) -> noisy depth with 0 = no measurement."""
    d = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    valid = d > 0
    sigma = params.depth_sigma0_m + params.depth_sigma2 * d**2
    noisy = d + rng.standard_normal(d.shape).astype(np.float32) * sigma
    jump = np.zeros_like(valid)
    dx = np.abs(np.diff(d, axis=1)) > 0.03
    dy = np.abs(np.diff(d, axis=0)) > 0.03
    jump[:, 1:] |= dx
    jump[:, :-1] |= dx
    jump[1:] |= dy
    jump[:-1] |= dy
    drop = (rng.random(d.shape) < params.dropout) | (jump & (rng.random(d.shape) < params.edge_dropout))
    return np.where(valid & ~drop, noisy, 0.0).astype(np.float32)


def box_prompt(mask: np.ndarray, pad: int = 4) -> str:
    ys, xs = np.nonzero(mask)
    h, w = mask.shape
    return (f"box:{max(xs.min() - pad, 0)},{max(ys.min() - pad, 0)},{min(xs.max() + pad, w - 1)},"
            f"{min(ys.max() + pad, h - 1)}")


def demo_stem(task: str, variant: str, seed: int) -> str:
    return f"synthetic_{task}_{variant}_{seed:04d}"


def make_demo(task_name: str, variant: str, seed: int, out_dir: str | os.PathLike, params: DemoParams = DemoParams(),
              scenario_file: str | os.PathLike | None = None, phase: str | None = None, progress=None) -> dict:
    """Renders one SYNTHETIC demo; writes ``<stem>.mcap``, ``<stem>.prompt.json`` and ``<stem>.gt.npz``
    in ``out_dir`` (each atomically, the recording first). Returns its manifest entry."""
    from h2a_drake.assets.objects import object_info
    from h2a_drake.config import load_scenario
    from h2a_drake.paths import DIAGRAMS_DIR
    from h2a_drake.tasks import get_task
    from h2a_drake.video.recording import McapWriter

    out_dir = Path(out_dir)
    scenario_file = Path(scenario_file) if scenario_file else DIAGRAMS_DIR / f"{task_name}.scenarios.yaml"
    scenario = load_scenario(scenario_file, variant)
    task = get_task(scenario.task)
    tool_name, target_name = tool_target_names(task, phase)
    tool_model = scenario.object(tool_name).model
    target_model = scenario.object(target_name).model
    tool, target = object_info(tool_model), object_info(target_model)
    layout_seed = seed + params.layout_offset
    X_WO = {k: v.GetAsMatrix4() for k, v in task.sample_object_poses(scenario, layout_seed).items()}
    rng = np.random.default_rng([seed, 7])
    kind = interaction_kind(scenario.task, target.kind)
    motion = motion_for(kind, tool, target, X_WO[tool_name], X_WO[target_name], params.n_frames, rng, params.fps,
                        params.tremor_m, params.tremor_deg)
    X_WB = X_WO[target_name]
    H = params.n_frames
    stem = demo_stem(scenario.task, scenario.variant, seed)
    others = {o.name: o.model for o in scenario.objects if o.name not in (tool_name, target_name)}
    with tempfile.TemporaryDirectory(prefix="h2a_demo_") as work:
        scene = DemoScene(tool_model, target_model, Path(work), params, seed=seed,
                          extra={f"other_{k}": m for k, m in others.items()})
        static = {f"other_{k}": X_WO[k] for k in others}
        # camera: the interaction centre seen from the side; retry until both objects are well in view: the
        # tool's whole path and the target's whole bounding box (a tall target pushes the camera back)
        p_tool = motion.X_WA[:, :3, 3]
        centre = 0.5 * (p_tool.mean(0) + X_WB[:3, 3]) + [0.0, 0.0, 0.05]
        margin = 40 * params.width / 640
        corners = target_extent_points(target, X_WB)
        seen = np.concatenate([p_tool, X_WB[None, :3, 3], corners])
        d_min = fitting_distance(scene.K, params.width, params.height, np.concatenate([corners, centre[None]]),
                                 margin / 2) if np.ptp(corners[:, 2]) > TALL_TARGET_M else 0.0
        for attempt in range(60):
            X_WC = _camera_candidates(rng, centre, p_tool[0, :2] - X_WB[:3, 3][:2], params, d_min)
            uv, z = _project(scene.K, X_WC, seen)
            n = p_tool.shape[0] + 1
            inside = (uv > margin) & (uv < [params.width - margin, params.height - margin])
            inside_box = (uv[n:] > margin / 2) & (uv[n:] < [params.width - margin / 2, params.height - margin / 2])
            if not (np.all(z > 0.2) and np.all(inside[:n]) and np.all(inside_box)):
                continue
            X_AH = grasp_pose(tool, grasp_side(kind, motion, X_WC, rng))
            X_WH = hand_poses(motion, X_AH, rng)
            _, _, label = scene.render({"tool": motion.X_WA[0], "target": X_WB, "hand": X_WH[0], **static}, X_WC)
            m_tool, m_target = scene.mask(label, "tool"), scene.mask(label, "target")
            area = params.width * params.height / (640 * 480)
            if m_tool.sum() > 600 * area and m_target.sum() > 1500 * area:
                break
        else:
            raise H2AError(f"{stem}: could not place a camera seeing both objects")
        meta = {"synthetic": "true", "generator": "h2a make-demos (Drake VTK render)", "task": scenario.task,
                "variant": scenario.variant, "seed": str(seed), "layout_seed": str(layout_seed), "interaction": kind,
                "tool": tool_name,
                "target": target_name, "tool_model": tool_model, "target_model": target_model,
                "fps": str(params.fps)}
        mcap_path = out_dir / f"{stem}.mcap"
        with McapWriter(mcap_path, meta, params.fps) as writer:
            for t in range(H):
                rgb, depth, _ = scene.render({"tool": motion.X_WA[t], "target": X_WB, "hand": X_WH[t], **static},
                                             X_WC, with_label=False)
                noisy_rgb = np.clip(rgb.astype(np.float32) + rng.normal(0, params.rgb_noise, rgb.shape), 0, 255)
                writer.write(noisy_rgb.astype(np.uint8), add_depth_noise(depth, rng, params), scene.K, X_WC)
                if progress is not None:
                    progress.update(1)
    prompt = {"synthetic": True, "source": mcap_path.name, "frame": 0, "tool": box_prompt(m_tool),
              "target": box_prompt(m_target), "how": "first-frame boxes from the render's label image"}
    write_json_atomic(out_dir / f"{stem}.prompt.json", prompt)
    X_BA = invert_transforms(X_WB) @ motion.X_WA
    save_npz_atomic(out_dir / f"{stem}.gt.npz", synthetic=True, X_WA=motion.X_WA, X_WB=X_WB, X_BA=X_BA, X_WH=X_WH,
                    X_WC=X_WC, K=scene.K, tool=tool_name, target=target_name, tool_model=tool_model,
                    target_model=target_model, segment_names=np.array(list(motion.segments)),
                    segment_starts=np.array(list(motion.segments.values())), seed=seed, layout_seed=layout_seed)
    return {"synthetic": True, "recording": mcap_path.name, "prompt": f"{stem}.prompt.json",
            "ground_truth": f"{stem}.gt.npz", "task": scenario.task, "variant": scenario.variant, "seed": seed,
            "layout_seed": layout_seed,
            "interaction": kind, "tool": tool_name, "target": target_name, "tool_model": tool_model,
            "target_model": target_model, "frames": H, "fps": params.fps}


def make_demos(task: str, variants: list[str], n: int, out_dir: str | os.PathLike, params: DemoParams = DemoParams(),
               seed: int = 0, scenario_file: str | os.PathLike | None = None, phase: str | None = None,
               show_progress: bool = True) -> list[dict]:
    """``n`` demos per variant (seeds ``seed .. seed+n-1``); updates ``out_dir/manifest.json``."""
    from tqdm import tqdm

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    entries, skipped = [], []
    with tqdm(total=len(variants) * n * params.n_frames, unit="frame", desc="make-demos (synthetic)",
              disable=not show_progress) as bar:
        for variant in variants:
            for k in range(n):
                try:
                    entries.append(make_demo(task, variant, seed + k, out_dir, params, scenario_file, phase, bar))
                except H2AError as e:
                    if "could not place a camera" not in str(e):
                        raise
                    # a layout where no sampled camera sees both objects: skip this seed, say so, go on
                    skipped.append({"variant": variant, "seed": seed + k, "reason": str(e)})
                    bar.write(f"make-demos: skipped {variant} seed {seed + k}: {e}")
                    bar.update(params.n_frames)
    if not entries:
        raise H2AError(f"make-demos: no demo could be made ({len(skipped)} skipped; first: {skipped[0]['reason']})")
    manifest_path = out_dir / "manifest.json"
    try:
        manifest = json.loads(manifest_path.read_text())
    except (OSError, ValueError):
        manifest = {}
    old = {e["recording"]: e for e in manifest.get("demos", [])}
    old.update({e["recording"]: e for e in entries})
    skipped_old = [x for x in manifest.get("skipped", []) if not any(
        x["variant"] == y["variant"] and x["seed"] == y["seed"] for y in skipped)]
    manifest = {"synthetic": True, "description": "SYNTHETIC human demonstrations rendered by h2a make-demos; "
                "*.gt.npz hold ground truth that extraction never reads", "demos": sorted(old.values(),
                key=lambda e: e["recording"]), "skipped": skipped_old + skipped}
    write_json_atomic(manifest_path, manifest)
    return entries
