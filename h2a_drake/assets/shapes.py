"""Primitive collision parts, their trimesh counterparts, and the writers for OBJ/MTL/SDF files.

A generated object is one rigid link named ``body``. Its collision geometry is a list of :class:`Part`
(boxes, cylinders, capsules, spheres, each posed in the body frame B by a 4×4 transform ``X_BP``), its
visual geometry one watertight trimesh (used for mass properties, the ``.obj`` visual and surface point
samples). Cylinders and capsules have their axis along the part frame's +z, as in SDFormat.
"""

from __future__ import annotations

from dataclasses import dataclass
from xml.sax.saxutils import escape

import numpy as np
import trimesh

#: Coulomb friction (static = dynamic) of every generated collision geometry (SIM-NOTES).
MU = 0.5
#: Compliant-hydroelastic properties of hanging-contact geometry (SIM-NOTES: mug handle, tree branches).
HYDRO_MODULUS = 5.0e6
HYDRO_RESOLUTION_HINT = 0.003

_SHAPES = {"box": 3, "cylinder": 2, "capsule": 2, "sphere": 1}


@dataclass(frozen=True, eq=False)
class Part:
    """One collision primitive posed in the body frame.

    ``size``: box ``(lx, ly, lz)``; cylinder and capsule ``(radius, length)`` (capsule length is the
    distance between its hemisphere centres); sphere ``(radius,)``.
    """

    shape: str
    size: tuple[float, ...]
    X_BP: np.ndarray
    compliant: bool = False
    #: Compliant parts only: the hydroelastic mesh's resolution hint (m); None: HYDRO_RESOLUTION_HINT.
    resolution_hint: float | None = None

    def __post_init__(self):
        if self.shape not in _SHAPES or len(self.size) != _SHAPES[self.shape]:
            raise ValueError(f"bad part {self.shape} {self.size}")
        if min(self.size) <= 0:
            raise ValueError(f"non-positive size {self.size}")

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact axis-aligned bounds of the primitive in the body frame."""
        R = self.X_BP[:3, :3]
        p = self.X_BP[:3, 3]
        if self.shape == "box":
            half = np.abs(R) @ (0.5 * np.asarray(self.size))
            return p - half, p + half
        if self.shape == "sphere":
            r = self.size[0]
            return p - r, p + r
        r, length = self.size
        axis = R[:, 2]
        ends = np.stack([p - 0.5 * length * axis, p + 0.5 * length * axis])
        if self.shape == "capsule":
            return ends.min(0) - r, ends.max(0) + r
        disc = r * np.sqrt(np.clip(1.0 - axis**2, 0.0, 1.0))
        return ends.min(0) - disc, ends.max(0) + disc

    def to_trimesh(self, sections: int = 48) -> trimesh.Trimesh:
        """A watertight mesh of the primitive in the body frame."""
        if self.shape == "box":
            return trimesh.creation.box(extents=self.size, transform=self.X_BP)
        if self.shape == "sphere":
            m = trimesh.creation.icosphere(subdivisions=3, radius=self.size[0])
            m.apply_translation(self.X_BP[:3, 3])
            return m
        r, length = self.size
        if self.shape == "cylinder":
            return trimesh.creation.cylinder(radius=r, height=length, sections=sections, transform=self.X_BP)
        m = trimesh.creation.capsule(height=length, radius=r, count=[sections // 2, sections // 2])
        m.apply_transform(self.X_BP)
        return m


def pose(R: np.ndarray | None = None, p=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4×4 transform from a rotation matrix (default identity) and a translation."""
    X = np.eye(4)
    if R is not None:
        X[:3, :3] = R
    X[:3, 3] = p
    return X


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z_to(direction) -> np.ndarray:
    """A rotation whose +z column is the unit vector ``direction``."""
    z = np.asarray(direction, float)
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def segment(kind: str, radius: float, p_start, p_end, compliant: bool = False) -> Part:
    """A capsule or cylinder whose axis runs from ``p_start`` to ``p_end`` (body frame)."""
    a, b = np.asarray(p_start, float), np.asarray(p_end, float)
    return Part(kind, (radius, float(np.linalg.norm(b - a))), pose(rot_z_to(b - a), 0.5 * (a + b)), compliant)


def revolve_profile(rz: np.ndarray, sections: int = 64) -> trimesh.Trimesh:
    """Solid of revolution about +z of a closed (r, z) polygon that starts and ends on the axis."""
    mesh = trimesh.creation.revolve(np.asarray(rz, float), sections=sections)
    if not mesh.is_watertight:
        raise ValueError("revolved profile is not watertight")
    return mesh


def union(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boolean union (manifold3d) of watertight meshes."""
    if len(meshes) == 1:
        return meshes[0]
    out = trimesh.boolean.union(meshes, engine="manifold")
    if not out.is_watertight:
        raise ValueError("mesh union is not watertight")
    return out


def write_obj(path, mesh: trimesh.Trimesh, mtl_name: str, material: str) -> None:
    """Writes ``mesh`` as OBJ with per-vertex normals (split at sharp edges) and one material."""
    clean = mesh.copy()
    clean.update_faces(clean.nondegenerate_faces(height=1e-9))  # unions leave zero-area slivers
    clean.remove_unreferenced_vertices()
    shaded = clean.smooth_shaded
    v = np.asarray(shaded.vertices)
    n = np.array(shaded.vertex_normals)
    bad = np.linalg.norm(n, axis=1) < 0.5
    if np.any(bad):  # a vertex whose faces cancel out: point it away from the centroid
        out = v[bad] - clean.centroid
        n[bad] = out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)
    f = np.asarray(shaded.faces) + 1
    lines = [f"# generated by h2a_drake.assets\nmtllib {mtl_name}\no {material}\n"]
    lines.append("".join(f"v {a:.6f} {b:.6f} {c:.6f}\n" for a, b, c in v))
    lines.append("".join(f"vn {a:.6f} {b:.6f} {c:.6f}\n" for a, b, c in n))
    lines.append(f"usemtl {material}\n")
    lines.append("".join(f"f {a}//{a} {b}//{b} {c}//{c}\n" for a, b, c in f))
    with open(path, "w") as fh:
        fh.write("".join(lines))


def write_mtl(path, material: str, rgb) -> None:
    r, g, b = rgb
    with open(path, "w") as fh:
        fh.write(
            f"newmtl {material}\nKa 0.1 0.1 0.1\nKd {r:.4f} {g:.4f} {b:.4f}\n"
            "Ks 0.2 0.2 0.2\nNs 20\nd 1.0\nillum 2\n"
        )


def _pose_text(X: np.ndarray) -> str:
    from scipy.spatial.transform import Rotation

    rpy = Rotation.from_matrix(X[:3, :3]).as_euler("xyz")  # SDFormat: fixed-axis roll, pitch, yaw
    vals = list(X[:3, 3]) + list(rpy)
    return " ".join(f"{x:.9g}" for x in vals)


def _geometry_text(part: Part) -> str:
    if part.shape == "box":
        return "<box><size>{:.9g} {:.9g} {:.9g}</size></box>".format(*part.size)
    if part.shape == "sphere":
        return f"<sphere><radius>{part.size[0]:.9g}</radius></sphere>"
    r, length = part.size
    return f"<{part.shape}><radius>{r:.9g}</radius><length>{length:.9g}</length></{part.shape}>"


def _proximity_text(part: Part) -> str:
    hydro = ""
    if part.compliant:
        hint = part.resolution_hint or HYDRO_RESOLUTION_HINT
        hydro = (
            "<drake:compliant_hydroelastic/>"
            f"<drake:hydroelastic_modulus>{HYDRO_MODULUS:.6g}</drake:hydroelastic_modulus>"
            f"<drake:mesh_resolution_hint>{hint:.6g}</drake:mesh_resolution_hint>"
        )
    return (
        f"<drake:proximity_properties>{hydro}<drake:mu_dynamic>{MU}</drake:mu_dynamic>"
        f"<drake:mu_static>{MU}</drake:mu_static></drake:proximity_properties>"
    )


def sdf_text(
    name: str,
    mass: float,
    p_BoBcm: np.ndarray,
    I_Bcm: np.ndarray,
    mesh_file: str,
    parts: list[Part],
) -> str:
    """SDFormat 1.9 text of a one-link model ``name`` with link ``body``.

    ``I_Bcm`` is the rotational inertia about the centre of mass, expressed in the body frame.
    """
    I = I_Bcm
    collisions = "\n".join(
        f"""      <collision name="collision_{i:02d}_{p.shape}">
        <pose>{_pose_text(p.X_BP)}</pose>
        <geometry>{_geometry_text(p)}</geometry>
        {_proximity_text(p)}
      </collision>"""
        for i, p in enumerate(parts)
    )
    return f"""<?xml version="1.0"?>
<!-- generated by h2a_drake.assets.objects; do not edit -->
<sdf version="1.9" xmlns:drake="http://drake.mit.edu">
  <model name="{escape(name)}">
    <link name="body">
      <inertial>
        <pose>{p_BoBcm[0]:.9g} {p_BoBcm[1]:.9g} {p_BoBcm[2]:.9g} 0 0 0</pose>
        <mass>{mass:.9g}</mass>
        <inertia>
          <ixx>{I[0, 0]:.9g}</ixx><ixy>{I[0, 1]:.9g}</ixy><ixz>{I[0, 2]:.9g}</ixz>
          <iyy>{I[1, 1]:.9g}</iyy><iyz>{I[1, 2]:.9g}</iyz><izz>{I[2, 2]:.9g}</izz>
        </inertia>
      </inertial>
      <visual name="visual">
        <geometry><mesh><uri>{escape(mesh_file)}</uri></mesh></geometry>
      </visual>
{collisions}
    </link>
  </model>
</sdf>
"""
