"""PAL TIAGo (mobile base, torso lift, 7-DoF arm) with the project's "wide" gripper, for Drake.

:func:`prepare_tiago` reads ``robots/tiago_description`` of the PyPI package ``example-robot-data``
(``robots/tiago_no_hand.urdf``, its meshes and ``config/collision/collision_parameters.yaml``) and writes,
under ``models/generated/tiago/`` (git-ignored)::

    tiago_base.urdf    model "tiago_base": the root link tiago_base_origin (welded to the world at X_WBase,
                       on the floor) -> prismatic base_x_joint -> prismatic base_y_joint -> revolute
                       base_yaw_joint -> base_footprint -> base_link (+ wheels, casters, antennas, cover,
                       torso_fixed_link, torso_fixed_column_link, all welded)
    tiago_torso.urdf   model "tiago_torso": torso_mount (welded to torso_fixed_link) -> prismatic
                       torso_lift_joint (0 .. 0.35 m) -> torso_lift_link (+ the head, welded: see below)
    tiago_arm.urdf     model "tiago_arm": arm_mount (welded to torso_lift_link) -> arm_1_joint .. arm_7_joint
                       -> arm_7_link -> arm_tool_link -> wrist_ft_link -> wrist_ft_tool_link (the flange)
    meshes/*.obj       visual meshes converted from the source's .stl (per-face normals, no material: the
                       URDF colour applies)
    tiago.srdf         disable_collisions pairs (generated, see "Collision filters")
    tiago_meta.json    mount transforms, home pose, the fitted collision primitives
    stamp.json         hash of the source files and of the converter version

The source's TIAGo has a differential-drive base (PMB2). Here the base is a **holonomic abstraction** of it:
three actuated, position-controlled joints x, y (prismatic) and yaw (revolute) between the floor and
base_footprint. A diff-drive base cannot move sideways instantly; a planner that uses this model must either
accept that (the base moves slowly, over short distances, between manipulation phases) or add the
non-holonomic constraint itself. The wheels and casters are visual only (no ground contact is simulated:
the planar joints carry the robot).

**Head.** head_1_joint (pan) and head_2_joint (tilt) become fixed joints at :data:`HEAD_Q` (pan 0, tilt
:data:`HEAD_TILT_DEFAULT`, looking down at a table in front of the robot); :func:`add_tiago` takes another
``head=(pan, tilt)`` and re-poses them at load time. The xtion camera frames are kept (a head camera for a
station).

**Hand.** The source's Hey5 hand is replaced by the project's "wide" gripper
(:class:`h2a_drake.grasping.hands.WideGripper`, model instance "tiago_hand") mounted where the Hey5 is mounted:
on wrist_ft_tool_link, whose +x points out of the wrist. The mount :data:`X_FLANGE_HAND` turns the hand so
that its approach axis +z is the flange's +x and its closing axis +y is the flange's +z, which is the axis of
the wrist's bend joint arm_6: the gripper's 18 cm palm lies along that axis, and the wrist bends across the
palm's thin (7 cm) side, so the palm clears arm_5 at large bends. (So hand x = flange y; as a rotation matrix
the columns x, y, z of the hand in the flange are (0,1,0), (0,0,1), (1,0,0).) The offset is half the
force-torque tool plate (4.875 mm) along +x, so that the palm's back face sits on the plate's outer face.
The TCP frame ``tiago_tcp`` is the hand's frame E (0.135 m along the hand's z beyond its base link, midway
between the pads), so it lies 0.1399 m beyond the flange origin.
The pads are tiled 2 x 2, as in the grasps verified for this hand (:mod:`h2a_drake.grasping.verify`), and
compliant hydroelastic, like the Panda's (a patch against the mug's compliant body).

**Collision geometry** is primitives only, never meshes: the source's primitive collisions (boxes,
cylinders, spheres) are kept; each source collision *mesh* is replaced by the smallest-volume enclosing box,
cylinder or sphere (fitted on the mesh's vertices in its oriented bounding box frame), or by two of them
when a cut across the mesh's long axis halves the volume (L-shaped links). The source's collision ``.dae``
files declare ``Y_UP`` but their coordinates are already in the link frame (they match the visual ``.stl``
files only when the up axis is ignored, as the ROS tools that use them do), so they are read raw.

**Collision filters** (``tiago.srdf``; SceneGraph filters through :func:`apply_tiago_collision_filters`):
``Adjacent`` pairs (the two sides of every moving joint, including their welded neighbours across the mount
welds), the ``Default`` blacklist of collision_parameters.yaml for links that exist here, two pairs disabled
by design (``Wrist``, ``Casing``: see :data:`_DESIGN_PAIRS`), then, over 1000 seeded random torso/arm
configurations, ``Always`` pairs (in collision in >= 95 % of them: overlap by construction) and ``Enclosure``
pairs (in collision in >= 5 % with the fitted primitives but never with the source's own collision meshes,
loaded as convex hulls for this comparison only: arm_1/arm_3 around arm_2, and arm_5/the palm at wrist
bends, where the enclosing cylinder is fuller than the tapered wrist). Every other pair stays checked; the
fraction of samples in which each frequently colliding checked pair collides is in ``tiago_meta.json``. The
home pose :data:`Q_HOME` is at least 1.5 cm from self-collision with the filters applied (tested).

**Actuation.** One actuator (a SimpleTransmission) per planning joint: the source's differential
transmission of arm_6/arm_7 becomes two independent actuators, as a position-controlled arm is commanded.
Torso and arm keep the source's limits, efforts, velocities and damping; the base gets :data:`BASE_EFFORT`,
:data:`BASE_VELOCITY` and +-:data:`BASE_XY_RANGE`, +-:data:`BASE_YAW_RANGE` about ``X_WBase``. Source inertias
that are not physically valid (the antennas' 1 mg) are replaced by a tiny valid one.

:func:`add_tiago` loads the four instances into a MultibodyPlant and returns :class:`TiagoHandles`.
Coordinates of the planning chain, in order (:data:`JOINT_NAMES`): base x, base y, base yaw, torso lift,
arm_1..arm_7 (11 positions, 11 actuators; plus the hand's two finger joints).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import importlib.metadata as importlib_metadata
import json
import os
import shutil
import sys
import tempfile
import time
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import Frame, ModelInstanceIndex

from h2a_drake.errors import H2AError
from h2a_drake.io import replace_dir
from h2a_drake.paths import GENERATED_DIR, MODELS_DIR, PACKAGE_NAME, package_url

SOURCE_DISTRIBUTION = "example-robot-data"
_SOURCE_MARKER = "robots/tiago_description/robots/tiago_no_hand.urdf"
_INSTALL_HINT = f"install the PyPI package {SOURCE_DISTRIBUTION} (pip install {SOURCE_DISTRIBUTION})"

#: Bump when the generated files change; the stamp hashes it.
TIAGO_CONVERTER_VERSION = "tiago-1"

TIAGO_DIR = GENERATED_DIR / "tiago"
BASE_URDF = "tiago_base.urdf"
TORSO_URDF = "tiago_torso.urdf"
ARM_URDF = "tiago_arm.urdf"
SRDF = "tiago.srdf"
META = "tiago_meta.json"
STAMP = "stamp.json"

BASE_JOINT_NAMES = ("base_x_joint", "base_y_joint", "base_yaw_joint")
TORSO_JOINT_NAMES = ("torso_lift_joint",)
ARM_JOINT_NAMES = tuple(f"arm_{i}_joint" for i in range(1, 8))
#: The planning chain, in coordinate order: base x, y, yaw, torso lift, arm 1..7.
JOINT_NAMES = BASE_JOINT_NAMES + TORSO_JOINT_NAMES + ARM_JOINT_NAMES
HEAD_JOINT_NAMES = ("head_1_joint", "head_2_joint")
FLANGE_LINK = "wrist_ft_tool_link"
TCP_FRAME_NAME = "tiago_tcp"
HAND_KIND = "wide"

#: Head pan/tilt the fixed head joints are built at, rad (negative tilt looks down).
HEAD_TILT_DEFAULT = -0.6
HEAD_Q = (0.0, HEAD_TILT_DEFAULT)
#: Base range about X_WBase (m, each of x and y) and yaw range (rad).
BASE_XY_RANGE = 3.0
BASE_YAW_RANGE = 2.0 * np.pi
#: Home: base at its origin, torso at 0.15 m, the arm folded beside the torso with the hand pointing up in
#: front of the base's left half (near PAL's "home" motion 0.20, -1.34, -0.20, 1.94, -1.57, 1.37, 0, at which the
#: wider gripper would touch the torso); at least 2 cm from every checked self-collision pair.
Q_ARM_HOME = np.array([0.30, -1.35, -0.45, 2.00, -1.60, 1.30, 0.0])
Q_HOME = np.concatenate([[0.0, 0.0, 0.0, 0.15], Q_ARM_HOME])

#: Mount of the wide gripper's base link on the flange wrist_ft_tool_link (see the module docstring).
FLANGE_PLATE_HALF = 0.00975 / 2.0
X_FLANGE_HAND = RigidTransform(RotationMatrix(np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])),
                               [FLANGE_PLATE_HALF, 0.0, 0.0])

#: Suggested PD gains (kp, kd) of the position-controlled actuators (SAP's implicit PD), for a station with
#: the robot's gravity compensated: the base moves ~66 kg, the torso ~19 kg, the arm ~11 kg (tested: they
#: hold the home pose to 2 mm in a 2 ms SAP plant).
PD_GAINS = {
    "base_x_joint": (4.0e4, 4.0e3), "base_y_joint": (4.0e4, 4.0e3), "base_yaw_joint": (8.0e3, 8.0e2),
    "torso_lift_joint": (4.0e4, 3.0e3),
    **{n: (600.0, 60.0) for n in ARM_JOINT_NAMES[:4]},
    **{n: (150.0, 10.0) for n in ARM_JOINT_NAMES[4:]},
}
#: Effort limits of the base joints (N, N, N·m); the torso and arm keep the source's.
BASE_EFFORT = (1000.0, 1000.0, 300.0)
BASE_VELOCITY = (1.0, 1.0, 1.0)

# Source links dropped (an IMU frame, and a laser frame 0.9 m behind the robot).
_DROPPED_LINKS = {"base_imu_link", "rgbd_laser_link"}
# Links whose source collision geometry is dropped: wheels and casters touch the floor at z = 0.
_NO_COLLISION_LINKS = {"wheel_left_link", "wheel_right_link"} | {
    f"caster_{fb}_{lr}_{k}_link" for fb in ("front", "back") for lr in ("left", "right") for k in (1, 2)}
_TORSO_LINKS = ("torso_lift_link", "head_1_link", "head_2_link", "xtion_link", "xtion_optical_frame",
                "xtion_depth_frame", "xtion_depth_optical_frame", "xtion_rgb_frame", "xtion_rgb_optical_frame")
_ARM_LINKS = tuple(f"arm_{i}_link" for i in range(1, 8)) + ("arm_tool_link", "wrist_ft_link", FLANGE_LINK)
#: Pairs disabled by design, with the reason written into the SRDF: the 5 mm tool disc between arm_7 and the
#: force-torque plate sits inside arm_5's enclosing cylinder at large wrist bends, as the plate does (the
#: source blacklists arm_5 against the plate); arm_1 only turns about the vertical and rides the lift, and
#: its box reaches the fixed column only through the lift's casing, which sits between them on the robot.
_DESIGN_PAIRS = (("arm_5_link", "arm_tool_link", "Wrist"), ("arm_1_link", "torso_fixed_column_link", "Casing"))
_ALWAYS_FRACTION = 0.95
_ENCLOSURE_FRACTION = 0.05
_N_FILTER_SAMPLES = 1000

_DRAKE_NS = "http://drake.mit.edu"
ET.register_namespace("drake", _DRAKE_NS)


# ----------------------------------------------------------------------------------------------------
# Source location
# ----------------------------------------------------------------------------------------------------


def tiago_source_dir() -> Path:
    """The installed ``robots/tiago_description`` folder of ``example-robot-data``.

    Raises:
        H2AError: the package is not installed, or lacks a file the preparation needs.
    """
    try:
        dist = importlib_metadata.distribution(SOURCE_DISTRIBUTION)
    except importlib_metadata.PackageNotFoundError:
        raise H2AError(f"TIAGo model source not found: {_INSTALL_HINT}") from None
    root = None
    for f in dist.files or ():
        if str(f).replace("\\", "/").endswith(_SOURCE_MARKER):
            root = Path(dist.locate_file(f)).resolve().parents[1]
            break
    if root is None:
        raise H2AError(f"{SOURCE_DISTRIBUTION} is installed but has no {_SOURCE_MARKER}: re{_INSTALL_HINT}")
    required = ["robots/tiago_no_hand.urdf", "config/collision/collision_parameters.yaml"]
    missing = [r for r in required if not (root / r).is_file()]
    if missing or not (root / "meshes").is_dir():
        raise H2AError(f"incomplete TIAGo source at {root} (missing {', '.join(missing) or 'meshes/'}): "
                       f"re{_INSTALL_HINT}")
    return root


def _mesh_source(src: Path, uri: str) -> Path:
    """The file a ``package://example-robot-data/robots/tiago_description/...`` URI names."""
    marker = "tiago_description/"
    if marker not in uri:
        raise H2AError(f"tiago_no_hand.urdf: unexpected mesh URI {uri!r}")
    path = src / uri.split(marker, 1)[1]
    if not path.is_file():
        raise H2AError(f"incomplete TIAGo source: {path} is missing: re{_INSTALL_HINT}")
    return path


def _source_files(src: Path) -> list[Path]:
    """The source files that determine the output, in a stable order."""
    root = _parse_xml(src / "robots/tiago_no_hand.urdf")
    meshes = {_mesh_source(src, m.get("filename")) for m in root.iter("mesh")}
    return [src / "robots/tiago_no_hand.urdf", src / "config/collision/collision_parameters.yaml"] + sorted(meshes)


def _source_hash(src: Path) -> str:
    h = hashlib.sha256()
    for f in _source_files(src):
        h.update(f.relative_to(src).as_posix().encode() + b"\0")
        h.update(f.read_bytes())
        h.update(b"\0")
    # The hand is part of the generated model (its URDF text is the project's own code).
    from h2a_drake.grasping.hands import get_hand

    h.update(get_hand(HAND_KIND).urdf_text().encode())
    # And the module's own choices that shape the output.
    h.update(repr((Q_HOME.tolist(), HEAD_Q, np.round(X_FLANGE_HAND.GetAsMatrix4(), 12).tolist(), _DESIGN_PAIRS,
                   _ALWAYS_FRACTION, _ENCLOSURE_FRACTION, _N_FILTER_SAMPLES, BASE_XY_RANGE, BASE_YAW_RANGE,
                   BASE_EFFORT, BASE_VELOCITY)).encode())
    return h.hexdigest()


# ----------------------------------------------------------------------------------------------------
# Meshes: visual conversion, collision primitives
# ----------------------------------------------------------------------------------------------------


def _parse_xml(path: Path) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise H2AError(f"cannot parse {path}: {exc}") from exc


def _floats(text: str | None, n: int = 3) -> np.ndarray:
    if not text:
        return np.zeros(n)
    return np.array([float(x) for x in text.split()])


def _read_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V,3), triangles (T,3)) of an .stl or .dae in the file's own coordinates (metres).

    COLLADA is read raw: node transforms and ``<unit>`` applied, ``<up_axis>`` ignored (see the module
    docstring: TIAGo's collision .dae files are mislabelled ``Y_UP``).
    """
    if path.suffix.lower() == ".stl":
        import trimesh

        mesh = trimesh.load(path, force="mesh")
        return np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
    if path.suffix.lower() != ".dae":
        raise H2AError(f"unsupported mesh format {path.suffix} ({path})")
    import collada

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        try:
            dae = collada.Collada(str(path), ignore=[collada.common.DaeUnsupportedError,
                                                     collada.common.DaeBrokenRefError])
        except Exception as exc:  # pycollada raises many types
            raise H2AError(f"cannot read COLLADA mesh {path}: {type(exc).__name__}: {exc}") from exc
        scale = float(getattr(dae.assetInfo, "unitmeter", None) or 1.0)
        verts, tris, n = [], [], 0
        for geom in dae.scene.objects("geometry") if dae.scene is not None else []:
            for prim in geom.primitives():
                if not isinstance(prim, collada.triangleset.BoundTriangleSet):
                    if hasattr(prim, "triangleset"):
                        prim = prim.triangleset()
                    else:
                        continue
                if prim.vertex is None or prim.vertex_index is None or len(prim.vertex_index) == 0:
                    continue
                # The bound vertex array (node transform applied) may be a source shared by several
                # primitives: keep the vertices this one's triangles use.
                used, local = np.unique(np.asarray(prim.vertex_index, np.int64).reshape(-1, 3), return_inverse=True)
                v = np.asarray(prim.vertex, float)[used] * scale
                verts.append(v)
                tris.append(local.reshape(-1, 3) + n)
                n += len(v)
    if not verts:
        raise H2AError(f"COLLADA mesh {path} contains no triangles")
    return np.vstack(verts), np.vstack(tris)


def _write_obj(obj: Path, V: np.ndarray, F: np.ndarray) -> Path:
    """A bare OBJ (vertices and faces only) of a triangle mesh; returns its path."""
    from h2a_drake.robots.meshes import _fmt_rows

    obj.parent.mkdir(parents=True, exist_ok=True)
    faces = ("f %d %d %d\n" * len(F)) % tuple((np.asarray(F, np.int64) + 1).ravel().tolist())
    obj.write_text(_fmt_rows("v", V, 9) + faces)
    return obj


def _stl_to_obj(stl: Path, obj: Path, name: str) -> int:
    """Writes an OBJ (per-face normals, no material) of an STL; returns its triangle count."""
    from h2a_drake.robots.meshes import _fmt_faces, _fmt_rows

    V, F = _read_mesh(stl)
    tri = V[F]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 1e-15, normals / np.maximum(length, 1e-15), np.array([0.0, 0.0, 1.0]))
    vn = np.repeat(np.arange(1, len(F) + 1)[:, None], 3, axis=1)
    obj.parent.mkdir(parents=True, exist_ok=True)
    obj.write_text(f"# converted from {stl.name} by h2a_drake.robots.tiago\no {name}\n"
                   + _fmt_rows("v", V, 7) + _fmt_rows("vn", normals, 5) + _fmt_faces(F + 1, None, vn))
    return len(F)


def _cylinder_frame(k: int) -> np.ndarray:
    """R (3,3) whose z column is axis k and whose frame is right-handed."""
    return np.column_stack([np.eye(3)[(k + 1) % 3], np.eye(3)[(k + 2) % 3], np.eye(3)[k]])


def _fit_one(P: np.ndarray, to_origin: np.ndarray | None = None) -> dict:
    """Smallest-volume box / cylinder / sphere enclosing points P (n,3), in P's frame.

    Fitted in a frame O (default: P's oriented bounding box frame; ``to_origin`` X_OP (4,4) to give another):
    the box is aligned with O; a cylinder along each of O's axes is centred on the middle of the points'
    extent across it; the sphere on the box centre.
    """
    import trimesh

    if to_origin is None:
        to_origin, _ = trimesh.bounds.oriented_bounds(P)
    X_PO = np.linalg.inv(to_origin)
    Q = P @ to_origin[:3, :3].T + to_origin[:3, 3]
    lo, hi = Q.min(axis=0), Q.max(axis=0)
    ext = hi - lo
    mid = 0.5 * (lo + hi)
    best = {"shape": "box", "size": ext, "X_OG": _pose(np.eye(3), mid), "volume": float(np.prod(ext))}
    for k in range(3):
        o = [i for i in range(3) if i != k]
        r = float(np.max(np.linalg.norm(Q[:, o] - mid[o], axis=1)))
        vol = float(np.pi * r * r * ext[k])
        if vol < best["volume"]:
            best = {"shape": "cylinder", "radius": r, "length": float(ext[k]), "X_OG": _pose(_cylinder_frame(k), mid),
                    "volume": vol}
    r = float(np.max(np.linalg.norm(Q - mid, axis=1)))
    if 4.0 / 3.0 * np.pi * r ** 3 < best["volume"]:
        best = {"shape": "sphere", "radius": r, "X_OG": _pose(np.eye(3), mid), "volume": 4.0 / 3.0 * np.pi * r ** 3}
    best["X"] = X_PO @ best.pop("X_OG")
    return best


def _pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R, p
    return X


def fit_primitives(V: np.ndarray, F: np.ndarray, *, split_gain: float = 0.5) -> list[dict]:
    """One or two primitives enclosing a triangle mesh (vertices V (n,3), triangles F (T,3)).

    Two when a plane across one of the mesh's oriented-bounding-box axes splits it into parts whose
    primitives (aligned with that box) have a total volume below ``split_gain`` times the single primitive's. The points where the
    mesh's edges cross the cut are added to both parts, so the union of the two still encloses the surface.

    Returns:
        dicts {"shape": "box"|"cylinder"|"sphere", "size" (3,) | "radius", "length", "X" (4,4) pose of the
        primitive in the mesh's frame, "volume"}.
    """
    import trimesh

    V = np.asarray(V, float)
    single = _fit_one(V)
    to_origin, _ = trimesh.bounds.oriented_bounds(V)
    Q = V @ to_origin[:3, :3].T + to_origin[:3, 3]
    a = np.concatenate([Q[F[:, 0]], Q[F[:, 1]], Q[F[:, 2]]])  # edge starts (3T,3)
    b = np.concatenate([Q[F[:, 1]], Q[F[:, 2]], Q[F[:, 0]]])
    best, best_vol = [single], single["volume"]
    for k in range(3):
        lo, hi = Q[:, k].min(), Q[:, k].max()
        for t in np.linspace(lo, hi, 9)[1:-1]:
            cross = (a[:, k] - t) * (b[:, k] - t) < 0.0
            s = (t - a[cross, k]) / (b[cross, k] - a[cross, k])
            cut = a[cross] + s[:, None] * (b[cross] - a[cross])
            parts = [np.vstack([Q[Q[:, k] <= t], cut]), np.vstack([Q[Q[:, k] >= t], cut])]
            if min(len(p) for p in parts) < 8 or min(np.ptp(p, axis=0).min() for p in parts) < 1e-6:
                continue
            fits = [_fit_one(p, np.eye(4)) for p in parts]  # aligned with the whole mesh's box
            vol = sum(f["volume"] for f in fits)
            if vol < split_gain * single["volume"] and vol < best_vol:
                X_VO = np.linalg.inv(to_origin)
                for f in fits:
                    f["X"] = X_VO @ f["X"]
                best, best_vol = fits, vol
    return best


# ----------------------------------------------------------------------------------------------------
# URDF generation
# ----------------------------------------------------------------------------------------------------


def _sub(parent: ET.Element, tag: str, **attrib) -> ET.Element:
    return ET.SubElement(parent, tag, {k: str(v) for k, v in attrib.items()})


def _fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.ravel(v))


def _origin_of(X: np.ndarray) -> dict:
    return {"xyz": _fmt(X[:3, 3]), "rpy": _fmt(RollPitchYaw(RotationMatrix(X[:3, :3])).vector())}


def _origin_matrix(elem: ET.Element | None) -> np.ndarray:
    origin = None if elem is None else elem.find("origin")
    if origin is None:
        return np.eye(4)
    return RigidTransform(RollPitchYaw(_floats(origin.get("rpy"))), _floats(origin.get("xyz"))).GetAsMatrix4()


def _tiny_inertial(link: ET.Element) -> None:
    inertial = _sub(link, "inertial")
    _sub(inertial, "mass", value="0.001")
    _sub(inertial, "inertia", ixx="1e-7", ixy="0", ixz="0", iyy="1e-7", iyz="0", izz="1e-7")


def _inertia_valid(inertia: ET.Element) -> bool:
    """True when a URDF ``<inertia>`` is physically valid (principal moments >= 0, triangle inequality)."""
    g = {k: float(inertia.get(k, 0.0)) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    moments = np.linalg.eigvalsh(np.array([[g["ixx"], g["ixy"], g["ixz"]], [g["ixy"], g["iyy"], g["iyz"]],
                                           [g["ixz"], g["iyz"], g["izz"]]]))
    tol = 1e-12 + 1e-9 * np.abs(moments).max()
    return bool(moments.min() >= -tol and moments[0] + moments[1] >= moments[2] - tol)


def _colours(root: ET.Element) -> dict[str, str]:
    out = {}
    for m in root.findall("material"):
        c = m.find("color")
        if c is not None:
            out[m.get("name")] = c.get("rgba")
    return out


def _build_link(src_link: ET.Element, src: Path, url_prefix: str, colours: dict[str, str],
                meshes: dict[Path, str], primitives: dict[str, list[dict]], *,
                hulls: dict[str, Path] | None = None) -> ET.Element:
    """A link with the source's inertial, visuals (OBJ meshes) and primitive collisions.

    With ``hulls`` (collision mesh URI -> OBJ file), a reference link instead: no visuals, and each source
    collision mesh kept as a convex hull of that OBJ.
    """
    name = src_link.get("name")
    link = ET.Element("link", {"name": name})
    inertial = src_link.find("inertial")
    if inertial is not None and float(inertial.find("mass").get("value")) > 0.0 \
            and _inertia_valid(inertial.find("inertia")):
        new = _sub(link, "inertial")
        if inertial.find("origin") is not None:
            _sub(new, "origin", **{k: inertial.find("origin").get(k, "0 0 0") for k in ("xyz", "rpy")})
        _sub(new, "mass", value=inertial.find("mass").get("value"))
        _sub(new, "inertia", **dict(inertial.find("inertia").attrib))
    else:  # massless frames (base_footprint), or an invalid source inertia (the antennas' 1 mg)
        _tiny_inertial(link)
    for i, vis in enumerate(src_link.findall("visual") if hulls is None else ()):
        geom_src = list(vis.find("geometry"))[0]
        new = _sub(link, "visual", name=f"{name}_visual{i}")
        new.append(ET.Element("origin", {k: vis.find("origin").get(k, "0 0 0") for k in ("xyz", "rpy")})
                   if vis.find("origin") is not None else ET.Element("origin", {"xyz": "0 0 0", "rpy": "0 0 0"}))
        geom = _sub(new, "geometry")
        if geom_src.tag == "mesh":
            path = _mesh_source(src, geom_src.get("filename"))
            _sub(geom, "mesh", filename=f"{url_prefix}/{meshes[path]}")
        else:
            _sub(geom, geom_src.tag, **dict(geom_src.attrib))
        mat = vis.find("material")
        if mat is not None:
            rgba = (mat.find("color").get("rgba") if mat.find("color") is not None
                    else colours.get(mat.get("name"), "0.7 0.7 0.7 1"))
            m = _sub(new, "material", name=f"tiago_{mat.get('name')}")
            _sub(m, "color", rgba=rgba)
    if name in _NO_COLLISION_LINKS:
        return link
    k = 0
    for col in src_link.findall("collision"):
        geom_src = list(col.find("geometry"))[0]
        X_LC = _origin_matrix(col)
        if geom_src.tag == "mesh" and hulls is not None:
            new = _sub(link, "collision", name=f"{name}_collision{k}")
            k += 1
            _sub(new, "origin", **_origin_of(X_LC))
            mesh = _sub(_sub(new, "geometry"), "mesh", filename=hulls[geom_src.get("filename")].resolve().as_uri())
            _sub(mesh, f"{{{_DRAKE_NS}}}declare_convex")
            continue
        if geom_src.tag == "mesh":
            items = [(f["shape"], f, X_LC @ f["X"]) for f in primitives[geom_src.get("filename")]]
        elif geom_src.tag in ("box", "cylinder", "sphere"):
            items = [(geom_src.tag, dict(geom_src.attrib), X_LC)]
        else:
            raise H2AError(f"tiago_no_hand.urdf: unexpected collision shape <{geom_src.tag}> on {name}")
        for shape, spec, X in items:
            new = _sub(link, "collision", name=f"{name}_collision{k}")
            k += 1
            _sub(new, "origin", **_origin_of(X))
            geom = _sub(new, "geometry")
            if "X" not in spec:  # a source primitive
                _sub(geom, shape, **spec)
            elif shape == "box":
                _sub(geom, "box", size=_fmt(spec["size"]))
            elif shape == "cylinder":
                _sub(geom, "cylinder", radius=f"{spec['radius']:.9g}", length=f"{spec['length']:.9g}")
            else:
                _sub(geom, "sphere", radius=f"{spec['radius']:.9g}")
    return link


def _joint(name: str, kind: str, parent: str, child: str, X_PC: np.ndarray, axis=None, limit=None,
           damping: float | None = None) -> ET.Element:
    joint = ET.Element("joint", {"name": name, "type": kind})
    _sub(joint, "origin", **_origin_of(X_PC))
    _sub(joint, "parent", link=parent)
    _sub(joint, "child", link=child)
    if axis is not None:
        _sub(joint, "axis", xyz=_fmt(axis))
    if limit is not None:
        _sub(joint, "limit", **{k: f"{v:.9g}" for k, v in limit.items()})
    if damping is not None:
        _sub(joint, "dynamics", damping=f"{damping:g}")
    return joint


def _transmission(robot: ET.Element, joint_name: str) -> None:
    tr = _sub(robot, "transmission", name=f"{joint_name}_transmission")
    ET.SubElement(tr, "type").text = "transmission_interface/SimpleTransmission"
    j = _sub(tr, "joint", name=joint_name)
    ET.SubElement(j, "hardwareInterface").text = "hardware_interface/EffortJointInterface"
    a = _sub(tr, "actuator", name=f"{joint_name}_motor")
    ET.SubElement(a, "mechanicalReduction").text = "1"


def _write_urdf(robot: ET.Element, path: Path) -> None:
    ET.indent(robot, space="  ")
    path.write_text('<?xml version="1.0"?>\n<!-- generated by h2a_drake.robots.tiago from example-robot-data; '
                    "do not edit -->\n" + ET.tostring(robot, encoding="unicode") + "\n")


def _head_transform(X_PJ: np.ndarray, q: float) -> np.ndarray:
    return X_PJ @ RigidTransform(RotationMatrix.MakeZRotation(float(q)), np.zeros(3)).GetAsMatrix4()


def _copy_joint(src_joint: ET.Element, kind: str | None = None, X_PC: np.ndarray | None = None,
                parent: str | None = None) -> ET.Element:
    """A source joint without mimic/safety/calibration/friction; ``kind`` overrides the type (fixed)."""
    kind = kind or src_joint.get("type")
    limit = None
    lim = src_joint.find("limit")
    if kind in ("revolute", "prismatic") and lim is not None:
        limit = {k: float(lim.get(k)) for k in ("lower", "upper", "effort", "velocity")}
    axis = _floats(src_joint.find("axis").get("xyz")) if kind != "fixed" and src_joint.find("axis") is not None \
        else None
    dyn = src_joint.find("dynamics")
    damping = float(dyn.get("damping")) if kind != "fixed" and dyn is not None and dyn.get("damping") else None
    return _joint(src_joint.get("name"), kind, parent or src_joint.find("parent").get("link"),
                  src_joint.find("child").get("link"), _origin_matrix(src_joint) if X_PC is None else X_PC,
                  axis, limit, damping)


def _generate(src: Path, out: Path, url_prefix: str, reference: Path | None = None) -> dict:
    """Writes the three URDFs and the visual meshes into ``out``; returns the metadata dict.

    With ``reference``, also writes there the same URDFs with the source's collision meshes (as convex
    hulls) instead of the fitted primitives, for :func:`_generate_srdf`'s comparison.
    """
    full = _parse_xml(src / "robots/tiago_no_hand.urdf")
    links = {e.get("name"): e for e in full.findall("link")}
    joints = {e.get("name"): e for e in full.findall("joint")}
    child_joint = {j.find("child").get("link"): j for j in joints.values()}
    colours = _colours(full)
    needed = set(_TORSO_LINKS) | set(_ARM_LINKS) | {"base_footprint", "base_link", "torso_fixed_link"}
    missing = sorted((needed - set(links)) | ((set(ARM_JOINT_NAMES) | set(HEAD_JOINT_NAMES) | {"torso_lift_joint"})
                                              - set(joints)))
    if missing:
        raise H2AError(f"tiago_no_hand.urdf of {SOURCE_DISTRIBUTION} lacks {', '.join(missing)}")

    # Visual meshes (STL -> OBJ) and collision primitives (from each collision mesh).
    meshes: dict[Path, str] = {}
    primitives: dict[str, list[dict]] = {}
    n_tri = 0
    for name, link in links.items():
        if name in _DROPPED_LINKS:
            continue
        for vis in link.findall("visual"):
            m = vis.find("geometry/mesh")
            if m is None:
                continue
            path = _mesh_source(src, m.get("filename"))
            if path not in meshes:
                rel = f"meshes/{path.parent.name}_{path.stem}.obj"
                if path.suffix.lower() != ".stl":
                    raise H2AError(f"unexpected visual mesh format {path.name} on {name}")
                n_tri += _stl_to_obj(path, out / rel, f"tiago_{path.stem}")
                meshes[path] = rel
        if name in _NO_COLLISION_LINKS:
            continue
        for col in link.findall("collision"):
            m = col.find("geometry/mesh")
            if m is not None and m.get("filename") not in primitives:
                scale = _floats(m.get("scale"), 3) if m.get("scale") else np.ones(3)
                V, F = _read_mesh(_mesh_source(src, m.get("filename")))
                primitives[m.get("filename")] = fit_primitives(V * scale, F)

    def build(link_of) -> tuple[ET.Element, ET.Element, ET.Element, dict]:
        """The three robots (base, torso, arm) with links from ``link_of``, and the head joints' X_PJ."""

        # Base: origin -> x -> y -> yaw -> base_footprint, then every link welded below it except torso/arm.
        base = ET.Element("robot", {"name": "tiago_base"})
        for virtual in ("tiago_base_origin", "base_x_link", "base_y_link"):
            _tiny_inertial(_sub(base, "link", name=virtual))
        lims = [(-BASE_XY_RANGE, BASE_XY_RANGE), (-BASE_XY_RANGE, BASE_XY_RANGE), (-BASE_YAW_RANGE, BASE_YAW_RANGE)]
        chain = ["tiago_base_origin", "base_x_link", "base_y_link", "base_footprint"]
        for i, (jn, axis) in enumerate(zip(BASE_JOINT_NAMES, [(1, 0, 0), (0, 1, 0), (0, 0, 1)])):
            limit = {"lower": lims[i][0], "upper": lims[i][1], "effort": BASE_EFFORT[i], "velocity": BASE_VELOCITY[i]}
            kind = "prismatic" if i < 2 else "revolute"
            base.append(_joint(jn, kind, chain[i], chain[i + 1], np.eye(4), axis, limit))
        torso_arm = set(_TORSO_LINKS) | set(_ARM_LINKS)
        base_links = [n for n in links if n not in torso_arm and n not in _DROPPED_LINKS]
        for n in base_links:
            base.append(link_of(n))
        for n in base_links:
            if n == "base_footprint":
                continue
            j = child_joint[n]
            if j.find("parent").get("link") in torso_arm:
                raise H2AError(f"tiago_no_hand.urdf: {n} hangs below the torso or arm; unexpected tree")
            base.append(_copy_joint(j, kind="fixed"))
        for jn in BASE_JOINT_NAMES:
            _transmission(base, jn)

        # Torso: mount (welded to torso_fixed_link) -> lift -> torso_lift_link + the fixed head and camera frames.
        torso = ET.Element("robot", {"name": "tiago_torso"})
        _tiny_inertial(_sub(torso, "link", name="torso_mount"))
        if joints["torso_lift_joint"].find("parent").get("link") != "torso_fixed_link":
            raise H2AError("tiago_no_hand.urdf: torso_lift_joint is not on torso_fixed_link")
        for n in _TORSO_LINKS:
            torso.append(link_of(n))
        torso.append(_copy_joint(joints["torso_lift_joint"], parent="torso_mount"))
        head_X_PJ = {}
        for n in _TORSO_LINKS[1:]:
            j = child_joint[n]
            if j.get("name") in HEAD_JOINT_NAMES:
                X_PJ = _origin_matrix(j)
                head_X_PJ[j.get("name")] = X_PJ.tolist()
                q = HEAD_Q[HEAD_JOINT_NAMES.index(j.get("name"))]
                torso.append(_copy_joint(j, kind="fixed", X_PC=_head_transform(X_PJ, q)))
            else:
                torso.append(_copy_joint(j, kind="fixed"))
        _transmission(torso, "torso_lift_joint")

        # Arm: mount (welded to torso_lift_link) -> arm_1..7 -> tool, force-torque plate, flange.
        arm = ET.Element("robot", {"name": "tiago_arm"})
        _tiny_inertial(_sub(arm, "link", name="arm_mount"))
        if joints["arm_1_joint"].find("parent").get("link") != "torso_lift_link":
            raise H2AError("tiago_no_hand.urdf: arm_1_joint is not on torso_lift_link")
        for n in _ARM_LINKS:
            arm.append(link_of(n))
        arm.append(_copy_joint(joints["arm_1_joint"], parent="arm_mount"))
        for n in _ARM_LINKS[1:]:
            j = child_joint[n]
            arm.append(_copy_joint(j, kind=None if j.get("name") in ARM_JOINT_NAMES else "fixed"))
        for jn in ARM_JOINT_NAMES:
            _transmission(arm, jn)
        return base, torso, arm, head_X_PJ

    base, torso, arm, head_X_PJ = build(
        lambda n: _build_link(links[n], src, url_prefix, colours, meshes, primitives))
    _write_urdf(base, out / BASE_URDF)
    _write_urdf(torso, out / TORSO_URDF)
    _write_urdf(arm, out / ARM_URDF)
    if reference is not None:
        # The same robot with the source's own collision geometry (meshes as convex hulls), no visuals.
        hulls = {}
        for uri in primitives:
            V, F = _read_mesh(_mesh_source(src, uri))
            hulls[uri] = _write_obj(reference / "hulls" / f"{len(hulls):02d}.obj", V, F)
        refs = build(lambda n: _build_link(links[n], src, url_prefix, colours, meshes, primitives, hulls=hulls))
        for robot, fname in zip(refs[:3], (BASE_URDF, TORSO_URDF, ARM_URDF)):
            _write_urdf(robot, reference / fname)
    from h2a_drake.grasping.hands import get_hand

    hand = get_hand(HAND_KIND)
    return {
        "hand": HAND_KIND,
        "X_flange_hand": X_FLANGE_HAND.GetAsMatrix4().tolist(),
        "X_hand_tcp": np.linalg.inv(hand.X_EBase).tolist(),
        "head_X_PJ": head_X_PJ,
        "head_q": list(HEAD_Q),
        "q_home": Q_HOME.tolist(),
        "joint_names": list(JOINT_NAMES),
        "visual_triangles": n_tri,
        "collision_primitives": {uri.split("tiago_description/", 1)[1]: [
            {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in f.items()} for f in fits]
            for uri, fits in sorted(primitives.items())},
    }


# ----------------------------------------------------------------------------------------------------
# Collision filters (SRDF)
# ----------------------------------------------------------------------------------------------------


def _yaml_blacklist(src: Path) -> list[tuple[str, str]]:
    import yaml

    data = yaml.safe_load((src / "config/collision/collision_parameters.yaml").read_text()) or {}
    pairs = (data.get("collision_model_parameters", {}).get("blacklist", {}) or {}).get("default", []) or []
    return [(p["first"], p["second"]) for p in pairs if "first" in p and "second" in p]


def _collision_plant(folder: Path):
    """(diagram, plant, scene_graph, handles) of a collision-only TIAGo built from ``folder``'s URDFs."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    handles = _load(plant, folder, RigidTransform(), prefix="", with_hand=True, head=HEAD_Q, visuals=False)
    plant.Finalize()
    return builder, plant, scene_graph, handles


def _pair_counts(builder, plant, scene_graph, handles, pairs, samples) -> dict[tuple[str, str], int]:
    """How many of ``samples`` (torso + arm coordinates) put each body pair in collision, ``pairs`` excluded."""
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    manager = scene_graph.collision_filter_manager()
    for a, b in pairs:
        ga = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(a).index())
        gb = plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(b).index())
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(GeometrySet(ga), GeometrySet(gb)))
    diagram = builder.Build()
    pc = plant.GetMyMutableContextFromRoot(diagram.CreateDefaultContext())
    idx = np.array([plant.GetJointByName(n).position_start() for n in JOINT_NAMES[3:]])
    q = plant.GetPositions(pc).copy()
    q[_finger_indices(plant, handles)] = 0.5 * _hand_max_width()
    inspector = scene_graph.model_inspector()
    counts: dict[tuple[str, str], int] = {}
    for s in samples:
        q[idx] = s
        plant.SetPositions(pc, q)
        seen = set()
        for p in plant.get_geometry_query_input_port().Eval(pc).ComputePointPairPenetration():
            seen.add(tuple(sorted((plant.GetBodyFromFrameId(inspector.GetFrameId(p.id_A)).name(),
                                   plant.GetBodyFromFrameId(inspector.GetFrameId(p.id_B)).name()))))
        for key in seen:
            counts[key] = counts.get(key, 0) + 1
    return counts


def _generate_srdf(src: Path, out: Path, reference: Path) -> dict:
    """Writes tiago.srdf from the URDFs in ``out`` (and the reference ones); returns the pair counts by reason.

    Adjacent, Default and the design pairs first; then, over :data:`_N_FILTER_SAMPLES` seeded random torso/arm
    configurations (the base moves the whole robot, so it does not matter), ``Always`` pairs (in collision in
    >= 95 % of them with the fitted primitives) and ``Enclosure`` pairs (in collision in >= 5 % with the
    primitives but in none with the source's own collision meshes: an artefact of the enclosing primitives
    around a joint, e.g. arm_1's and arm_3's boxes around arm_2).
    """
    builder, plant, scene_graph, handles = _collision_plant(out)
    bodies = _robot_bodies(plant, handles)
    names = {int(b.index()): b.name() for b in bodies if plant.GetCollisionGeometriesForBody(b)}
    welded = {int(b.index()): {int(w.index()) for w in plant.GetBodiesWeldedTo(b)} for b in bodies}

    pairs: dict[tuple[str, str], str] = {}

    def add(a: str, b: str, reason: str) -> None:
        if a != b:
            pairs.setdefault(tuple(sorted((a, b))), reason)

    # Adjacent: both sides of each moving joint, with everything welded to either side.
    for j in (plant.get_joint(i) for i in plant.GetJointIndices()):
        if j.num_positions() == 0 or j.parent_body().index() == plant.world_body().index():
            continue
        for a in welded.get(int(j.parent_body().index()), ()):
            for b in welded.get(int(j.child_body().index()), ()):
                if a in names and b in names:
                    add(names[a], names[b], "Adjacent")
    present = set(names.values())
    for a, b in _yaml_blacklist(src):
        if a in present and b in present:
            add(a, b, "Default")
    for a, b, reason in _DESIGN_PAIRS:
        add(a, b, reason)

    idx = np.array([plant.GetJointByName(n).position_start() for n in JOINT_NAMES[3:]])
    lo, hi = plant.GetPositionLowerLimits()[idx], plant.GetPositionUpperLimits()[idx]
    samples = np.random.default_rng(0).uniform(lo, hi, (_N_FILTER_SAMPLES, len(idx)))
    fixed = list(pairs)
    counts = _pair_counts(builder, plant, scene_graph, handles, fixed, samples)
    counts_ref = _pair_counts(*_collision_plant(reference), fixed, samples)
    for key, c in sorted(counts.items()):
        if c >= _ALWAYS_FRACTION * _N_FILTER_SAMPLES:
            add(*key, "Always")
        elif c >= _ENCLOSURE_FRACTION * _N_FILTER_SAMPLES and counts_ref.get(key, 0) == 0:
            add(*key, "Enclosure")

    robot = ET.Element("robot", {"name": "tiago"})
    for (a, b), reason in sorted(pairs.items()):
        _sub(robot, "disable_collisions", link1=a, link2=b, reason=reason)
    ET.indent(robot, space="  ")
    (out / SRDF).write_text('<?xml version="1.0"?>\n<!-- generated by h2a_drake.robots.tiago: Adjacent (joint '
                            "neighbours), Default (collision_parameters.yaml), Wrist/Casing (by design), Always "
                            "(>= 95 % of random samples), Enclosure (primitive artefacts) -->\n"
                            + ET.tostring(robot, encoding="unicode") + "\n")
    by_reason: dict[str, int] = {}
    for reason in pairs.values():
        by_reason[reason] = by_reason.get(reason, 0) + 1
    frequent = {f"{a}|{b}": [c / _N_FILTER_SAMPLES, counts_ref.get((a, b), 0) / _N_FILTER_SAMPLES]
                for (a, b), c in sorted(counts.items()) if (a, b) not in pairs and c >= 0.01 * _N_FILTER_SAMPLES}
    return {"by_reason": by_reason, "checked_pairs_in_collision_fraction": frequent}


# ----------------------------------------------------------------------------------------------------
# Preparation
# ----------------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _locked(lock_path: Path) -> Iterator[None]:
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_path, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _is_up_to_date(out: Path, source_hash: str) -> bool:
    try:
        stamp = json.loads((out / STAMP).read_text())
    except (OSError, ValueError):
        return False
    files = [out / n for n in (BASE_URDF, TORSO_URDF, ARM_URDF, SRDF, META)] + \
        [out / m for m in stamp.get("meshes", [])]
    return (stamp.get("source_hash") == source_hash and stamp.get("converter_version") == TIAGO_CONVERTER_VERSION
            and all(p.is_file() for p in files))


def prepare_tiago(force: bool = False, progress: bool = True, *, out_dir: str | Path | None = None) -> Path:
    """Converts the example-robot-data TIAGo (with the wide gripper) into Drake-loadable files.

    Idempotent: skips all work when ``stamp.json`` matches the hash of the source files (and of the hand's
    URDF) and :data:`TIAGO_CONVERTER_VERSION`, and every output exists. Otherwise everything is written to a
    temporary sibling folder renamed into place only when complete, under a file lock.

    Args:
        force: rebuild even when up to date.
        progress: one-line progress messages on stderr.
        out_dir: target folder (default ``models/generated/tiago``); the URDFs always reference meshes as
            ``package://h2a_models/generated/tiago/...``, so only the default folder is loadable by
            :func:`add_tiago`.

    Returns:
        The folder.

    Raises:
        H2AError: the source package is missing or malformed.
    """
    out = Path(out_dir) if out_dir is not None else TIAGO_DIR
    src = tiago_source_dir()
    source_hash = _source_hash(src)
    if not force and _is_up_to_date(out, source_hash):
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    with _locked(out.parent / f".{out.name}.lock"):
        if not force and _is_up_to_date(out, source_hash):
            return out
        t0 = time.perf_counter()
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
        try:
            if progress:
                print(f"tiago: preparing Drake models from {src} -> {out}", file=sys.stderr)
            url_prefix = package_url(TIAGO_DIR.relative_to(MODELS_DIR).as_posix())
            reference = tmp / ".reference"
            meta = _generate(src, tmp, url_prefix, reference=reference)
            meta["collision_filters"] = _generate_srdf(src, tmp, reference)
            shutil.rmtree(reference)
            (tmp / META).write_text(json.dumps(meta, indent=2) + "\n")
            meshes = sorted(p.relative_to(tmp).as_posix() for p in (tmp / "meshes").glob("*.obj"))
            (tmp / STAMP).write_text(json.dumps({
                "source": SOURCE_DISTRIBUTION,
                "source_version": importlib_metadata.version(SOURCE_DISTRIBUTION),
                "source_hash": source_hash,
                "converter_version": TIAGO_CONVERTER_VERSION,
                "meshes": meshes,
            }, indent=2) + "\n")
            os.chmod(tmp, 0o755)
            replace_dir(tmp, out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if progress:
            n_prim = sum(len(v) for v in meta["collision_primitives"].values())
            n_pairs = sum(meta["collision_filters"]["by_reason"].values())
            print(f"tiago: {len(meshes)} meshes ({meta['visual_triangles']} triangles), {n_prim} fitted collision "
                  f"primitives, {n_pairs} filter pairs, 3 URDFs written in {time.perf_counter() - t0:.2f} s",
                  file=sys.stderr)
    return out


# ----------------------------------------------------------------------------------------------------
# Loading into a plant
# ----------------------------------------------------------------------------------------------------


@dataclass
class TiagoHandles:
    """What :func:`add_tiago` added.

    Attributes:
        base: model instance ``{prefix}tiago_base`` (x, y, yaw: 3 positions, 3 actuators).
        torso: model instance ``{prefix}tiago_torso`` (the lift: 1 position, 1 actuator; the fixed head).
        arm: model instance ``{prefix}tiago_arm`` (arm_1..7: 7 positions, 7 actuators).
        hand: model instance ``{prefix}tiago_hand`` (the wide gripper: 2 positions, 2 actuators), or None.
        base_frame: tiago_base_origin's body frame, welded to the world at X_WBase (the floor point under the
            base at zero base coordinates; +x forward).
        ee_frame: the TCP frame ``tiago_tcp`` (the hand's E: +z approach, +y closing axis).
        flange_frame: wrist_ft_tool_link's body frame (where the hand is mounted).
        joint_names: the planning chain, :data:`JOINT_NAMES` (11).
        arm_joint_names, base_joint_names, torso_joint_names: its parts.
        finger_joint_names: the hand's (left +y, right -y); empty without a hand.
        q_home: :data:`Q_HOME` (11,), in ``joint_names`` order.
        hand_kind: "wide".
    """

    base: ModelInstanceIndex
    torso: ModelInstanceIndex
    arm: ModelInstanceIndex
    hand: ModelInstanceIndex | None
    base_frame: Frame
    ee_frame: Frame
    flange_frame: Frame
    joint_names: tuple[str, ...] = JOINT_NAMES
    arm_joint_names: tuple[str, ...] = ARM_JOINT_NAMES
    base_joint_names: tuple[str, ...] = BASE_JOINT_NAMES
    torso_joint_names: tuple[str, ...] = TORSO_JOINT_NAMES
    finger_joint_names: tuple[str, ...] = ()
    q_home: np.ndarray = field(default_factory=lambda: Q_HOME.copy())
    hand_kind: str = HAND_KIND

    @property
    def instances(self) -> tuple[ModelInstanceIndex, ...]:
        """The robot's model instances (base, torso, arm, and the hand when present)."""
        return (self.base, self.torso, self.arm) + ((self.hand,) if self.hand is not None else ())

    def joints(self, plant) -> list:
        """The 11 planning-chain joints, in :attr:`joint_names` order."""
        where = [self.base] * 3 + [self.torso] + [self.arm] * 7
        return [plant.GetJointByName(n, m) for n, m in zip(self.joint_names, where)]

    def q_indices(self, plant) -> np.ndarray:
        """(11,) indices of the planning chain's coordinates in the plant's position vector."""
        return np.array([j.position_start() for j in self.joints(plant)])


def _hand_max_width() -> float:
    from h2a_drake.grasping.hands import get_hand

    return get_hand(HAND_KIND).max_width


def _finger_indices(plant, handles: TiagoHandles) -> np.ndarray:
    if handles.hand is None:
        return np.zeros(0, int)
    return np.array([plant.GetJointByName(n, handles.hand).position_start() for n in handles.finger_joint_names])


def _robot_bodies(plant, handles: TiagoHandles) -> list:
    return [plant.get_body(b) for m in handles.instances for b in plant.GetBodyIndices(m)]


def _add_urdf(parser, root: ET.Element, model_name: str, *, visuals: bool):
    root = ET.fromstring(ET.tostring(root))
    root.set("name", model_name)
    if not visuals:
        for link in root.iter("link"):
            for vis in link.findall("visual"):
                link.remove(vis)
    plant = parser.plant()
    if plant.HasModelInstanceNamed(model_name):
        raise H2AError(f"the plant already has a model instance named {model_name!r}: pass another prefix")
    ET.register_namespace("drake", _DRAKE_NS)
    (instance,) = parser.AddModelsFromString(ET.tostring(root, encoding="unicode"), "urdf")
    return instance


def _load(plant, folder: Path, X_WBase: RigidTransform, *, prefix: str, with_hand: bool, head, visuals: bool
          ) -> TiagoHandles:
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.tree import FixedOffsetFrame

    from h2a_drake.grasping.hands import _make_pads_compliant, _split_pads, get_hand

    meta = json.loads((folder / META).read_text()) if (folder / META).is_file() else None
    parser = Parser(plant)
    if not parser.package_map().Contains(PACKAGE_NAME):
        parser.package_map().Add(PACKAGE_NAME, str(MODELS_DIR))
    base = _add_urdf(parser, _parse_xml(folder / BASE_URDF), f"{prefix}tiago_base", visuals=visuals)
    torso_root = _parse_xml(folder / TORSO_URDF)
    head = tuple(float(h) for h in head)
    if len(head) != 2 or not np.all(np.isfinite(head)):
        raise H2AError(f"head must be (pan, tilt) in rad, got {head}")
    if meta is not None and head != tuple(meta["head_q"]):
        for j in torso_root.findall("joint"):
            if j.get("name") in HEAD_JOINT_NAMES:
                name = j.get("name")
                X = _head_transform(np.asarray(meta["head_X_PJ"][name]), head[HEAD_JOINT_NAMES.index(name)])
                j.find("origin").attrib.update(_origin_of(X))
    torso = _add_urdf(parser, torso_root, f"{prefix}tiago_torso", visuals=visuals)
    arm = _add_urdf(parser, _parse_xml(folder / ARM_URDF), f"{prefix}tiago_arm", visuals=visuals)
    base_frame = plant.GetFrameByName("tiago_base_origin", base)
    plant.WeldFrames(plant.world_frame(), base_frame, X_WBase)
    plant.WeldFrames(plant.GetFrameByName("torso_fixed_link", base), plant.GetFrameByName("torso_mount", torso))
    plant.WeldFrames(plant.GetFrameByName("torso_lift_link", torso), plant.GetFrameByName("arm_mount", arm))
    flange = plant.GetFrameByName(FLANGE_LINK, arm)
    gripper = get_hand(HAND_KIND)
    X_BaseE = RigidTransform(np.linalg.inv(gripper.X_EBase))
    if with_hand:
        root = ET.fromstring(gripper.urdf_text())
        _split_pads(root, 2, 2)  # as in the grasps verified for this hand
        _make_pads_compliant(root, gripper.pad_modulus)  # a patch on compliant parts, as the Panda's pads
        hand = _add_urdf(parser, root, f"{prefix}tiago_hand", visuals=visuals)
        hand_base = plant.GetFrameByName(gripper.base_link_name, hand)
        plant.WeldFrames(flange, hand_base, X_FLANGE_HAND)
        ee = plant.AddFrame(FixedOffsetFrame(TCP_FRAME_NAME, hand_base, X_BaseE))
        fingers = tuple(gripper.finger_joint_names)
    else:
        hand = None
        ee = plant.AddFrame(FixedOffsetFrame(TCP_FRAME_NAME, flange, X_FLANGE_HAND @ X_BaseE, arm))
        fingers = ()
    return TiagoHandles(base=base, torso=torso, arm=arm, hand=hand, base_frame=base_frame, ee_frame=ee,
                        flange_frame=flange, finger_joint_names=fingers)


def add_tiago(plant, scene_graph=None, X_WBase: RigidTransform = RigidTransform(), *, with_hand: bool = True,
              prefix: str = "", head: tuple[float, float] = HEAD_Q) -> TiagoHandles:
    """Adds TIAGo (base, torso, arm and the wide gripper) to an un-finalized MultibodyPlant.

    Prepares the models first when needed (:func:`prepare_tiago`, a no-op when up to date). Welds
    tiago_base_origin to the world at ``X_WBase``, the torso to torso_fixed_link, the arm to torso_lift_link
    and the gripper to the flange at :data:`X_FLANGE_HAND`. With ``scene_graph``, also applies the collision
    filters (:func:`apply_tiago_collision_filters`); otherwise call that yourself.

    The plant's positions of the three robot instances, in instance order base, torso, arm, are
    :data:`JOINT_NAMES` (use :meth:`TiagoHandles.q_indices`). PD gains are not set: a discrete (SAP) station
    sets them (suggestions: :data:`PD_GAINS`, :func:`set_tiago_pd_gains`).

    Args:
        plant: a MultibodyPlant, not yet finalized.
        scene_graph: its SceneGraph, to apply the collision filters now (optional).
        X_WBase: pose of tiago_base_origin (the floor under the base) in the world.
        with_hand: also add the gripper (without it, ``tiago_tcp`` is fixed on the flange at the same pose).
        prefix: model instance names become ``{prefix}tiago_base`` etc.
        head: (pan, tilt) of the fixed head joints, rad.

    Raises:
        H2AError: the plant is finalized, a model of that name exists, or the source is missing.
    """
    if plant.is_finalized():
        raise H2AError("add_tiago needs a MultibodyPlant that is not finalized yet")
    if not isinstance(X_WBase, RigidTransform):
        raise H2AError(f"X_WBase must be a pydrake RigidTransform, got {type(X_WBase).__name__}")
    out = prepare_tiago(progress=True)
    handles = _load(plant, out, X_WBase, prefix=prefix, with_hand=with_hand, head=head, visuals=True)
    if scene_graph is not None:
        apply_tiago_collision_filters(plant, scene_graph, handles)
    return handles


def srdf_disabled_pairs(srdf_path: str | Path | None = None) -> list[tuple[str, str]]:
    """The (link1, link2) ``disable_collisions`` pairs of tiago.srdf (default: the prepared copy)."""
    path = Path(srdf_path) if srdf_path is not None else prepare_tiago(progress=False) / SRDF
    return [(e.get("link1"), e.get("link2")) for e in _parse_xml(path).iter("disable_collisions")]


def apply_tiago_collision_filters(plant, scene_graph, handles: TiagoHandles) -> int:
    """Excludes collisions between each tiago.srdf pair (across the robot's instances); returns the count.

    Pairs naming a link that is not in the plant (the hand without ``with_hand``) are skipped. Call after
    :func:`add_tiago`, before creating any Context (it edits the SceneGraph's model).

    Raises:
        H2AError: the plant is not registered with a SceneGraph.
    """
    from pydrake.geometry import CollisionFilterDeclaration, GeometrySet

    if not plant.geometry_source_is_registered():
        raise H2AError("apply_tiago_collision_filters: the plant is not registered with a SceneGraph")

    def frame_id(link: str):
        for instance in handles.instances:
            if plant.HasBodyNamed(link, instance):
                return plant.GetBodyFrameIdOrThrow(plant.GetBodyByName(link, instance).index())
        return None

    manager = scene_graph.collision_filter_manager()
    count = 0
    for a, b in srdf_disabled_pairs():
        fa, fb = frame_id(a), frame_id(b)
        if fa is None or fb is None:
            continue
        manager.Apply(CollisionFilterDeclaration().ExcludeBetween(GeometrySet(fa), GeometrySet(fb)))
        count += 1
    return count


def set_tiago_pd_gains(plant, handles: TiagoHandles, gains: dict[str, tuple[float, float]] | None = None,
                       hand_gains: tuple[float, float] | None = None) -> None:
    """Sets PD gains on the robot's actuators (default :data:`PD_GAINS`; the hand's own finger gains).

    For a discrete (SAP) plant, before Finalize; each instance's desired state input port must then be
    connected.
    """
    from pydrake.multibody.tree import JointActuatorIndex, PdControllerGains

    from h2a_drake.grasping.hands import get_hand

    gains = dict(PD_GAINS if gains is None else gains)
    if hand_gains is None:
        h = get_hand(HAND_KIND)
        hand_gains = (h.finger_kp, h.finger_kd)
    for n in handles.finger_joint_names:
        gains.setdefault(n, hand_gains)
    instances = {int(m) for m in handles.instances}
    for i in range(plant.num_actuators()):
        actuator = plant.get_joint_actuator(JointActuatorIndex(i))
        if int(actuator.model_instance()) in instances and actuator.joint().name() in gains:
            kp, kd = gains[actuator.joint().name()]
            actuator.set_controller_gains(PdControllerGains(p=kp, d=kd))


__all__ = [
    "ARM_JOINT_NAMES",
    "BASE_JOINT_NAMES",
    "HEAD_Q",
    "JOINT_NAMES",
    "PD_GAINS",
    "Q_HOME",
    "TCP_FRAME_NAME",
    "TIAGO_DIR",
    "TORSO_JOINT_NAMES",
    "TiagoHandles",
    "X_FLANGE_HAND",
    "add_tiago",
    "apply_tiago_collision_filters",
    "fit_primitives",
    "prepare_tiago",
    "set_tiago_pd_gains",
    "srdf_disabled_pairs",
    "tiago_source_dir",
]
