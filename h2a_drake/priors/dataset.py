"""Training data for the priors: the on-disk format, its loader and checks, rigid augmentation, and a
SYNTHETIC generator for tests and demonstrations.

Format: a folder with ``manifest.json`` and one ``.npz`` per demonstration::

    manifest.json = {"format": "h2a-prior-dataset", "version": 1,
                     "kind": "object_object" | "agent_object",
                     "hand": null | "<hand name>",          # agent_object: whose grasps these are
                     "label": "synthetic" | "extracted" | ...,
                     "samples": [{"file": "s0000.npz", "split": "train" | "heldout"}, ...],
                     "meta": {...free-form provenance...}}

    object_object npz:  P_A (N, 3) tool cloud in tool frame A;  P_B (Nb, 3) target cloud in target frame B;
                        X_BA (H_any, 4, 4) tool frame A in target frame B per step (resampled to H = 16).
    agent_object npz:   P_A (N, 3) object cloud in its frame A;  X_AE (H_any, 4, 4) hand frame E in A;
                        width () or (H_any,) grasp width in metres (resampled to 16 per-step values).

Frames A and B are the video pipeline's (origin at the cloud centroid, axes of the world at frame 0), but
any frames work as long as the clouds and the poses use the same ones. Units: metres.

The data hash (:func:`dataset_hash`) covers the manifest and every listed file's bytes, so a checkpoint
records exactly which data it learnt from.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from h2a_drake.errors import H2AError
from h2a_drake.io import save_npz_atomic, write_json_atomic
from h2a_drake.priors.rotations import is_rigid, random_rotations, resample_poses, yaw_matrices

FORMAT = "h2a-prior-dataset"
KINDS = ("object_object", "agent_object")
HORIZON = 16


@dataclass
class PriorDataset:
    """A loaded dataset; clouds resampled to ``num_points`` rows each (a fixed random subset, or repeats).

    P_A (S, N, 3) float32; P_B (S, N, 3) or None; X (S, 16, 4, 4) float64 (X_BA or X_AE);
    width (S, 16) or None; split (S,) str; files (S,) str.
    """

    kind: str
    P_A: np.ndarray
    P_B: np.ndarray | None
    X: np.ndarray
    width: np.ndarray | None
    split: np.ndarray
    files: list[str]
    hand: str | None
    label: str
    hash: str
    root: Path
    cloud_frame: str | None = None  # object_object: the object-frame convention of P_A, P_B, X (None: unrecorded)
    #: (S,) str: each sample's group (agent_object: the object its grasp was verified on), or None when the
    #: manifest records none; training can draw the groups equally often (``train.balance_groups``).
    group: np.ndarray | None = None

    def subset(self, split: str) -> np.ndarray:
        return np.flatnonzero(self.split == split)


# ----------------------------------------------------------------------------------------------- reading


def dataset_hash(root: str | Path) -> str:
    """sha256 over manifest.json and the bytes of every file it lists, in order."""
    root = Path(root)
    manifest = _read_manifest(root)
    h = hashlib.sha256((root / "manifest.json").read_bytes())
    for s in manifest["samples"]:
        h.update(s["file"].encode())
        h.update(hashlib.sha256((root / s["file"]).read_bytes()).digest())
    return h.hexdigest()


def _read_manifest(root: Path) -> dict:
    path = root / "manifest.json"
    if not path.is_file():
        raise H2AError(f"{root}: not a prior dataset (no manifest.json)")
    try:
        m = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise H2AError(f"{path}: invalid JSON ({e.msg} at line {e.lineno})") from None
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        raise H2AError(f"{path}: not a {FORMAT} manifest")
    if m.get("kind") not in KINDS:
        raise H2AError(f"{path}: kind must be one of {', '.join(KINDS)}, got {m.get('kind')!r}")
    samples = m.get("samples")
    if not isinstance(samples, list) or not samples:
        raise H2AError(f"{path}: 'samples' must be a non-empty list")
    for s in samples:
        if not isinstance(s, dict) or not isinstance(s.get("file"), str) or s.get("split") not in ("train", "heldout"):
            raise H2AError(f"{path}: each sample needs 'file' and 'split' (train|heldout), got {s!r}")
    return m


def _cloud(arr, name: str, where: str) -> np.ndarray:
    a = np.asarray(arr)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1:
        raise H2AError(f"{where}: {name} must have shape (N, 3) with N >= 1, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise H2AError(f"{where}: {name} contains NaN or inf")
    return a.astype(np.float64)


def _poses(arr, name: str, where: str) -> np.ndarray:
    a = np.asarray(arr, dtype=np.float64)
    if a.ndim != 3 or a.shape[1:] != (4, 4) or a.shape[0] < 1:
        raise H2AError(f"{where}: {name} must have shape (H, 4, 4) with H >= 1, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise H2AError(f"{where}: {name} contains NaN or inf")
    if not is_rigid(a):
        raise H2AError(f"{where}: {name} is not a sequence of rigid transforms")
    return a


def _resample_cloud(P: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    idx = rng.choice(P.shape[0], n, replace=P.shape[0] < n)
    return P[idx]


def load_sample(path: Path, kind: str) -> dict:
    """One demonstration, validated: P_A, P_B (object_object), X (H_any, 4, 4), width (agent_object)."""
    where = str(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise H2AError(f"{where}: file not found") from None
    except Exception as e:  # zipfile / pickle errors: a corrupt file
        raise H2AError(f"{where}: cannot read npz ({type(e).__name__})") from None
    need = ("P_A", "P_B", "X_BA") if kind == "object_object" else ("P_A", "X_AE", "width")
    missing = [k for k in need if k not in d]
    if missing:
        raise H2AError(f"{where}: missing array(s) {', '.join(missing)} for a {kind} sample")
    out = {"P_A": _cloud(d["P_A"], "P_A", where)}
    if kind == "object_object":
        out["P_B"] = _cloud(d["P_B"], "P_B", where)
        out["X"] = _poses(d["X_BA"], "X_BA", where)
    else:
        X = _poses(d["X_AE"], "X_AE", where)
        w = np.asarray(d["width"], dtype=np.float64)
        if w.ndim == 0:
            w = np.full(X.shape[0], float(w))
        if w.shape != (X.shape[0],):
            raise H2AError(f"{where}: width must be a scalar or have shape ({X.shape[0]},), got {w.shape}")
        if not np.all(np.isfinite(w)):
            raise H2AError(f"{where}: width contains NaN or inf")
        out["X"], out["width"] = X, w
    return out


def load_dataset(root: str | Path, num_points: int = 512, kind: str | None = None, seed: int = 0) -> PriorDataset:
    """Loads and checks a dataset folder; every cloud is resampled to ``num_points`` (seeded), every
    trajectory to 16 steps."""
    root = Path(root)
    m = _read_manifest(root)
    if kind is not None and m["kind"] != kind:
        raise H2AError(f"{root}: dataset kind is {m['kind']}, expected {kind}")
    rng = np.random.default_rng(seed)
    PA, PB, X, W = [], [], [], []
    for s in m["samples"]:
        d = load_sample(root / s["file"], m["kind"])
        PA.append(_resample_cloud(d["P_A"], num_points, rng))
        if "P_B" in d:
            PB.append(_resample_cloud(d["P_B"], num_points, rng))
        X.append(resample_poses(d["X"], HORIZON))
        if "width" in d:
            s_in = np.arange(len(d["width"]), dtype=float)
            W.append(np.interp(np.linspace(0, len(d["width"]) - 1, HORIZON), s_in, d["width"]))
    split = np.array([s["split"] for s in m["samples"]])
    groups = [s.get("group") for s in m["samples"]]
    group = np.array(groups) if all(g is not None for g in groups) else None
    if not np.any(split == "train"):
        raise H2AError(f"{root}: no sample has split 'train'")
    return PriorDataset(
        kind=m["kind"], P_A=np.stack(PA).astype(np.float32), P_B=np.stack(PB).astype(np.float32) if PB else None,
        X=np.stack(X), width=np.stack(W) if W else None, split=split, files=[s["file"] for s in m["samples"]],
        hand=m.get("hand"), label=str(m.get("label", "")), hash=dataset_hash(root), root=root,
        cloud_frame=m.get("cloud_frame"), group=group)


# ----------------------------------------------------------------------------------------------- writing


def write_dataset(root: str | Path, kind: str, samples: list[dict], splits: list[str], *, label: str,
                  hand: str | None = None, meta: dict | None = None, cloud_frame: str | None = None,
                  groups: list[str] | None = None) -> Path:
    """Writes samples (dicts of the npz arrays above) and the manifest (last, atomically); ``groups``, one
    per sample, are recorded in the manifest (see :attr:`PriorDataset.group`)."""
    if groups is not None and len(groups) != len(samples):
        raise H2AError(f"{len(groups)} groups for {len(samples)} samples")
    if kind not in KINDS:
        raise H2AError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, (s, sp) in enumerate(zip(samples, splits)):
        name = f"s{i:05d}.npz"
        save_npz_atomic(root / name, **s)
        entries.append({"file": name, "split": sp, **({"group": str(groups[i])} if groups is not None else {})})
    write_json_atomic(root / "manifest.json", {"format": FORMAT, "version": 1, "kind": kind, "hand": hand,
                                               "label": label, "samples": entries, "meta": meta or {},
                                               **({"cloud_frame": cloud_frame} if cloud_frame else {})})
    return root


# ------------------------------------------------------------------------------------------ augmentation


@dataclass
class AugmentConfig:
    """Random re-choice of the object frames, applied exactly to clouds and trajectories together.

    A new tool frame A' = A * Y_A (and target frame B' = B * Y_B) re-expresses the same physical data:
    P_A' = Y_A^-1 P_A, P_B' = Y_B^-1 P_B, X_B'A' = Y_B^-1 X_BA Y_A (object_object) and X_A'E = Y_A^-1 X_AE
    (agent_object; the hand frame E is the robot's and is never re-chosen). Y = (R, d): R a yaw about +z
    (keeps gravity, which pouring and hanging depend on) or uniform on SO(3); d ~ N(0, translation_std^2 I).

    ``rotation`` is for A; ``target_rotation`` for B: ``shared`` uses A's Y (one rigid change of both
    frames), ``none`` keeps B as recorded. Rotating B about a rotationally symmetric target makes every
    approach direction equally likely (more diverse particles for steering, but a min-of-K score against the
    recorded direction then measures that spread too).

    ``origin_jitter_m`` (object_object only) shifts the origins of A and B *independently* and horizontally,
    after the rotation: Y_A <- Y_A T(d_A), Y_B <- Y_B T(d_B), d = (dx, dy, 0), dx, dy ~ N(0, origin_jitter_m^2).
    A cloud frame's x, y is its cloud's centroid, which leans towards the cameras that saw it: 1.5 cm for the
    mug tree in the single-camera demos, in a direction that changes with the demo's viewpoint, and 0.1 cm in
    the robot's three fused cameras. Without the jitter a prior learns the hang relative to that leaning
    origin; with it, the origin carries no information, and the prior has to place the tool from the clouds'
    shapes (where the branch and the handle are), which the robot's cameras see as the demo camera did.
    Measured on HangMugTree (session 5, 1.5 cm, 8000 steps): with it fewer unsteered hang samples threaded a
    branch on the robot's own clouds (S1 seeds 0, 1, 2: 15, 27, 5 of 64, against 42, 46, 2 without), so no
    shipped config uses it; 24 demonstrations are too few to learn where the branch is from the cloud alone.
    """

    rotation: str = "yaw"              # tool / object frame A: "none" | "yaw" | "so3"
    target_rotation: str = "yaw"       # target frame B: "none" | "yaw" | "so3" | "shared"
    yaw_range_deg: float = 180.0       # yaw ~ U(-range, range)
    translation_std: float = 0.0       # metres, frame-origin shift (A, and B unless target_rotation is none)
    origin_jitter_m: float = 0.0       # metres, independent horizontal origin shifts of A and B (object_object)

    def validate(self) -> None:
        if self.rotation not in ("none", "yaw", "so3"):
            raise H2AError(f"augment.rotation must be none, yaw or so3, got {self.rotation!r}")
        if self.target_rotation not in ("none", "yaw", "so3", "shared"):
            raise H2AError(f"augment.target_rotation must be none, yaw, so3 or shared, got {self.target_rotation!r}")
        if self.translation_std < 0 or self.yaw_range_deg < 0 or self.origin_jitter_m < 0:
            raise H2AError("augment.translation_std, augment.yaw_range_deg and augment.origin_jitter_m must be >= 0")

    def to_dict(self) -> dict:
        return asdict(self)


def random_frames(n: int, cfg: AugmentConfig, generator: torch.Generator, rotation: str | None = None) -> torch.Tensor:
    """(n, 4, 4) float64 random frame changes Y (rotation kind ``rotation``, default ``cfg.rotation``)."""
    rotation = cfg.rotation if rotation is None else rotation
    Y = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    if rotation == "none" and cfg.translation_std == 0:
        return Y
    if rotation == "yaw":
        a = math.radians(cfg.yaw_range_deg)
        Y[:, :3, :3] = yaw_matrices((torch.rand(n, generator=generator, dtype=torch.float64) * 2 - 1) * a)
    elif rotation == "so3":
        Y[:, :3, :3] = random_rotations(n, generator, dtype=torch.float64)
    if cfg.translation_std > 0:
        Y[:, :3, 3] = torch.randn(n, 3, generator=generator, dtype=torch.float64) * cfg.translation_std
    return Y


def _horizontal_shifts(n: int, std: float, generator: torch.Generator) -> torch.Tensor:
    """(n, 4, 4) pure translations (dx, dy, 0), dx, dy ~ N(0, std^2)."""
    T = torch.eye(4, dtype=torch.float64).repeat(n, 1, 1)
    T[:, :2, 3] = torch.randn(n, 2, generator=generator, dtype=torch.float64) * std
    return T


def _inv(Y: torch.Tensor) -> torch.Tensor:
    Ri = Y[..., :3, :3].transpose(-1, -2)
    out = torch.eye(4, dtype=Y.dtype).repeat(*Y.shape[:-2], 1, 1)
    out[..., :3, :3] = Ri
    out[..., :3, 3] = -(Ri @ Y[..., :3, 3:4])[..., 0]
    return out


def _apply(Y: torch.Tensor, P: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) x (B, N, 3) -> (B, N, 3)."""
    return P @ Y[:, :3, :3].transpose(1, 2).to(P.dtype) + Y[:, None, :3, 3].to(P.dtype)


def augment(kind: str, P_A: torch.Tensor, P_B: torch.Tensor | None, X: torch.Tensor, cfg: AugmentConfig,
            generator: torch.Generator):
    """Batched exact augmentation. P_A (B, N, 3), P_B (B, N, 3) | None, X (B, H, 4, 4) float64.
    Returns (P_A', P_B', X')."""
    jitter = kind == "object_object" and cfg.origin_jitter_m > 0
    if cfg.rotation == "none" and cfg.translation_std == 0 and not jitter and \
            (kind != "object_object" or cfg.target_rotation == "none"):
        return P_A, P_B, X
    B = X.shape[0]
    Y_A = random_frames(B, cfg, generator)
    if kind == "object_object":
        if cfg.target_rotation == "shared":
            Y_B = Y_A
        elif cfg.target_rotation == "none":
            Y_B = torch.eye(4, dtype=torch.float64).repeat(B, 1, 1)
        else:
            Y_B = random_frames(B, cfg, generator, cfg.target_rotation)
        if jitter:
            Y_A, Y_B = Y_A @ _horizontal_shifts(B, cfg.origin_jitter_m, generator), \
                Y_B @ _horizontal_shifts(B, cfg.origin_jitter_m, generator)
    Yi_A = _inv(Y_A)
    P_A = _apply(Yi_A, P_A)
    if kind == "object_object":
        Yi_B = _inv(Y_B)
        P_B = _apply(Yi_B, P_B)
        X = Yi_B[:, None] @ X @ Y_A[:, None]
    else:
        X = Yi_A[:, None] @ X
    return P_A, P_B, X


# --------------------------------------------------------------------------------------------- synthetic


def _cup_cloud(r: float, h: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """SYNTHETIC cup: open cylinder side + bottom + a spout bump on +x at the rim; centroid at the origin."""
    k_side, k_bot = int(n * 0.7), int(n * 0.2)
    k_sp = n - k_side - k_bot
    a = rng.uniform(0, 2 * np.pi, k_side)
    side = np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(0, h, k_side)], -1)
    rr, b = r * np.sqrt(rng.uniform(0, 1, k_bot)), rng.uniform(0, 2 * np.pi, k_bot)
    bot = np.stack([rr * np.cos(b), rr * np.sin(b), np.zeros(k_bot)], -1)
    spout = np.array([r + 0.012, 0.0, h]) + rng.normal(0, 0.004, (k_sp, 3))
    P = np.concatenate([side, bot, spout])
    return P - P.mean(0), P.mean(0)


def _bowl_cloud(r: float, h: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """SYNTHETIC bowl: a frustum wall (bottom radius 0.6 r, rim radius r) and bottom; centroid at the origin."""
    k_wall = int(n * 0.75)
    u, a = rng.uniform(0, 1, k_wall), rng.uniform(0, 2 * np.pi, k_wall)
    rad = r * (0.6 + 0.4 * u)
    wall = np.stack([rad * np.cos(a), rad * np.sin(a), h * u], -1)
    k_bot = n - k_wall
    rr, b = 0.6 * r * np.sqrt(rng.uniform(0, 1, k_bot)), rng.uniform(0, 2 * np.pi, k_bot)
    P = np.concatenate([wall, np.stack([rr * np.cos(b), rr * np.sin(b), np.zeros(k_bot)], -1)])
    return P - P.mean(0)


def _smooth(s):
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _rot(axis: str, ang: float) -> np.ndarray:
    c, s = np.cos(ang), np.sin(ang)
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _interp_traj(p0, p1, R0, R1, H: int, rot_delay: float = 0.0) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    s = np.linspace(0, 1, H)
    X = np.tile(np.eye(4), (H, 1, 1))
    X[:, :3, 3] = p0 + _smooth(s)[:, None] * (p1 - p0)
    sr = _smooth(np.clip((s - rot_delay) / (1 - rot_delay), 0, 1))
    X[:, :3, :3] = Slerp([0, 1], Rotation.from_matrix(np.stack([R0, R1])))(sr).as_matrix()
    return X


def synthetic_object_object(rng: np.random.Generator, n_points: int = 512, H: int = 24) -> dict:
    """One SYNTHETIC pour: a cup A (radius, height, spout on +x_A) brought over a bowl B from one of two
    sides and tilted so that the spout points down. The final pose depends on both clouds: height above B
    on both heights, offset on the bowl radius, tilt on the cup radius."""
    rA, hA = rng.uniform(0.03, 0.045), rng.uniform(0.08, 0.13)
    rB, hB = rng.uniform(0.06, 0.1), rng.uniform(0.04, 0.08)
    (P_A, _), P_B = _cup_cloud(rA, hA, n_points, rng), _bowl_cloud(rB, hB, n_points, rng)
    side = rng.choice([-1.0, 1.0])
    psi = 0.0 if side < 0 else np.pi               # spout towards the bowl's centre
    R0 = _rot("z", psi)
    tilt = np.radians(115.0 - 800.0 * (rA - 0.03))
    R1 = R0 @ _rot("y", tilt)
    p0 = np.array([side * 0.25, 0.0, 0.18]) + rng.normal(0, 0.01, 3)
    p1 = np.array([side * (0.35 * rB + hA / 2), 0.0, hB / 2 + 0.6 * hA + 0.02])
    X_BA = _interp_traj(p0, p1, R0, R1, H, rot_delay=0.4)
    return {"P_A": P_A.astype(np.float32), "P_B": P_B.astype(np.float32), "X_BA": X_BA}


def synthetic_agent_object(rng: np.random.Generator, n_points: int = 512, H: int = 16) -> dict:
    """One SYNTHETIC grasp of a cup A: the hand approaches the cup's side opposite the spout along +x_A
    (hand +z = approach), from 0.12 m back, at a height in the upper half, gripper open 0.08 m and
    closing to the cup's diameter over the last quarter. Two modes: hand x axis up or down."""
    rA, hA = rng.uniform(0.025, 0.038), rng.uniform(0.08, 0.13)
    P_A, c = _cup_cloud(rA, hA, n_points, rng)
    zg = rng.uniform(0.5, 0.85) * hA
    # hand frame: z_E = +x_A (approach), x_E = +-z_A, y_E = z x x
    flip = rng.choice([-1.0, 1.0])
    zE, xE = np.array([1.0, 0, 0]), np.array([0, 0, flip])
    R = np.stack([xE, np.cross(zE, xE), zE], -1)
    p1 = np.array([-rA - 0.005, 0.0, zg]) - c
    p0 = p1 - 0.12 * zE
    X_AE = _interp_traj(p0, p1, R, R, H)
    s = np.linspace(0, 1, H)
    width = np.where(s < 0.75, 0.08, 0.08 + (2 * rA - 0.08) * _smooth((s - 0.75) / 0.25))
    return {"P_A": P_A.astype(np.float32), "X_AE": X_AE, "width": width}


def make_synthetic_dataset(root: str | Path, kind: str, n_train: int, n_heldout: int, seed: int = 0,
                           n_points: int = 512, hand: str = "synthetic_parallel_gripper") -> Path:
    """Writes a SYNTHETIC dataset (label "synthetic") of ``n_train + n_heldout`` demonstrations."""
    if kind not in KINDS:
        raise H2AError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if n_train < 1 or n_heldout < 0:
        raise H2AError("need n_train >= 1 and n_heldout >= 0")
    rng = np.random.default_rng(seed)
    gen = synthetic_object_object if kind == "object_object" else synthetic_agent_object
    samples = [gen(rng, n_points) for _ in range(n_train + n_heldout)]
    from h2a_drake.video.fitting import CLOUD_FRAME

    # Synthetic object-object clouds are generated in frames of the project's convention.
    return write_dataset(root, kind, samples, ["train"] * n_train + ["heldout"] * n_heldout, label="synthetic",
                         cloud_frame=CLOUD_FRAME if kind == "object_object" else None,
                         hand=hand if kind == "agent_object" else None,
                         meta={"generator": f"h2a_drake.priors.dataset.synthetic_{kind}", "seed": seed})
