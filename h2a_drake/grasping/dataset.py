"""τ^e trajectories, rigid augmentation, and the on-disk D_ro (robot–object grasp data) format.

τ^e (paper §3): H = 16 end-effector (TCP, frame E) poses in the object frame A, from the pre-grasp to the
grasp, plus the grasp width. Pose h (h = 0 … 15) is the grasp X_AE moved back along its own approach axis
−z_E by ``approach_distance · (1 − h/15)``: h = 0 is the pre-grasp (8 cm back by default), h = 15 the grasp.
This is the straight path the verifier drives (:mod:`~h2a_drake.grasping.verify`), spaced uniformly.

D_ro on disk (``DRO_FORMAT_VERSION`` = 1), written by ``h2a gen-grasps``::

    OUT/
      manifest.json              {"format": "h2a-dro", "version": 1, "hand": ..., "objects": {name: {...counts,
                                  failure reasons, files...}}, "params": {...}, "conventions": {...}}
      dro/<object>.npz           one file per object (below)
      graspgen/<object>.json     GraspGen-compatible grasps of every verified candidate (below)
      work/<object>/...          resume state (candidates.npz, chunk_*.json); safe to delete when done

``dro/<object>.npz`` (load with ``np.load(path)``, no pickle needed; or :func:`load_dro`):

============  ==================  =========================================================================
key           shape, dtype        meaning
============  ==================  =========================================================================
P_A           (N,3) float32       object-frame surface point cloud (N = 2048 by default), metres
X_AE          (K,16,4,4) float32  τ^e of each *verified positive* grasp: TCP poses in A, pre-grasp → grasp
width         (K,) float32        grasp width (distance between the contacts the pads close on), m
width_open    (K,) float32        finger opening during the approach (τ^e's poses 0..15), m
kind          (K,) int8           0 antipodal (mesh), 1 antipodal (point cloud), 2 handle grasp
candidate     (K,) int32          index of the grasp among the object's verified candidates
T_aug         (M,4,4) float64     rigid augmentations (M may be 0): sample j is (T_j·P_A, T_j·X_AE)
meta          () str              JSON: object, hand, H, approach_distance, units, frames, seed, version
============  ==================  =========================================================================

Augmentation applies one rigid transform T (a new "object frame" A' with X_A'A = T) to the cloud and to
every pose of τ^e together: P' = T·P, X' = T·X. The grasp relation X_AE⁻¹·p (a point in the hand frame)
is unchanged, exactly (:func:`augment`).

``graspgen/<object>.json`` follows GraspGen's grasp dataset format: ``{"object": {"file", "scale"},
"grasps": {"transforms": (K,4,4) poses of the gripper's *base link* in the object frame,
"object_in_gripper": (K,) bool}}`` — the base link is :attr:`Hand.X_EBase` away from E (Panda:
``panda_hand``, 10.34 cm behind the TCP along z; fingers close along the base link's y).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from h2a_drake.errors import H2AError
from h2a_drake.io import save_npz_atomic, write_json_atomic

H = 16
DRO_FORMAT_VERSION = 1


def approach_trajectory(X_AE: np.ndarray, approach_distance: float = 0.08, horizon: int = H) -> np.ndarray:
    """τ^e poses (K, horizon, 4, 4) from the pre-grasp to the grasp for grasp poses X_AE (K,4,4) or (4,4)."""
    X = np.asarray(X_AE, float)
    single = X.ndim == 2
    X = X[None] if single else X
    if X.shape[1:] != (4, 4):
        raise H2AError(f"approach_trajectory: X_AE must be (K,4,4), got {X.shape}")
    back = approach_distance * (1.0 - np.linspace(0.0, 1.0, horizon))  # (H,)
    tau = np.repeat(X[:, None], horizon, axis=1)
    tau[..., :3, 3] -= back[None, :, None] * X[:, None, :3, 2]
    return tau[0] if single else tau


def random_rigid_transforms(n: int, rng: np.random.Generator, *, rotation: str = "so3",
                            translation: float = 0.2) -> np.ndarray:
    """(n,4,4) random rigid transforms: rotation uniform on SO(3) ("so3"), about z only ("yaw") or none;
    translation uniform in [−translation, translation]³."""
    from scipy.spatial.transform import Rotation

    if rotation not in ("so3", "yaw", "none"):
        raise H2AError(f"random_rigid_transforms: rotation must be so3, yaw or none, got {rotation!r}")
    T = np.repeat(np.eye(4)[None], int(n), axis=0)
    if rotation == "so3":
        T[:, :3, :3] = Rotation.random(int(n), random_state=rng).as_matrix()
    elif rotation == "yaw":
        T[:, :3, :3] = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi, (int(n), 1))).as_matrix()
    T[:, :3, 3] = rng.uniform(-translation, translation, (int(n), 3))
    return T


def augment(P_A: np.ndarray, X_AE: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Applies the rigid transform T (4,4) to a cloud (N,3) and to poses (..., 4, 4) together."""
    T = np.asarray(T, float)
    P = np.asarray(P_A, float) @ T[:3, :3].T + T[:3, 3]
    X = np.einsum("ij,...jk->...ik", T, np.asarray(X_AE, float))
    return P, X


# ----------------------------------------------------------------------------------------------------
# Files


def write_dro(path: str | Path, *, P_A, X_AE, width, width_open, kind, candidate, meta: dict,
              T_aug: np.ndarray | None = None) -> None:
    """Writes one object's ``dro/<object>.npz`` atomically (see the module docstring)."""
    X_AE = np.asarray(X_AE, np.float32)
    K = len(X_AE)
    if X_AE.shape[1:] != (H, 4, 4) and K:
        raise H2AError(f"write_dro: X_AE must be (K,{H},4,4), got {X_AE.shape}")
    meta = dict(meta, version=DRO_FORMAT_VERSION, H=H)
    save_npz_atomic(
        path,
        P_A=np.asarray(P_A, np.float32),
        X_AE=X_AE.reshape(K, H, 4, 4),
        width=np.asarray(width, np.float32).reshape(K),
        width_open=np.asarray(width_open, np.float32).reshape(K),
        kind=np.asarray(kind, np.int8).reshape(K),
        candidate=np.asarray(candidate, np.int32).reshape(K),
        T_aug=np.zeros((0, 4, 4)) if T_aug is None else np.asarray(T_aug, float),
        meta=np.array(json.dumps(meta, sort_keys=True)),
    )


def load_dro(path: str | Path) -> dict:
    """One object's D_ro: the npz arrays plus ``meta`` decoded to a dict. H2AError if unreadable."""
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError) as exc:
        raise H2AError(f"cannot read D_ro file {path}: {exc}") from None
    missing = {"P_A", "X_AE", "width", "meta"} - set(data)
    if missing:
        raise H2AError(f"{path} is not a D_ro file (missing {', '.join(sorted(missing))})")
    data["meta"] = json.loads(str(data["meta"]))
    return data


def iter_samples(data: dict, augmented: bool = True):
    """Yields (P, X_AE (K,16,4,4), width) per sample: the original, then each augmentation T_j."""
    yield data["P_A"], data["X_AE"], data["width"]
    if augmented:
        for T in data.get("T_aug", np.zeros((0, 4, 4))):
            P, X = augment(data["P_A"], data["X_AE"], T)
            yield P.astype(np.float32), X.astype(np.float32), data["width"]


def graspgen_dict(object_file: str, X_AE: np.ndarray, success: np.ndarray, X_EBase: np.ndarray,
                  scale: float = 1.0, **extra) -> dict:
    """GraspGen's per-object grasp JSON: base-link poses ``X_AE · X_EBase`` and the success mask."""
    X = np.asarray(X_AE, float).reshape(-1, 4, 4) @ np.asarray(X_EBase, float)
    return {
        "object": {"file": object_file, "scale": float(scale)},
        "grasps": {"transforms": X.tolist(), "object_in_gripper": [bool(s) for s in np.asarray(success).ravel()]},
        **extra,
    }


def write_graspgen(path: str | Path, object_file: str, X_AE, success, X_EBase, **extra) -> None:
    write_json_atomic(path, graspgen_dict(object_file, X_AE, success, X_EBase, **extra))


__all__ = ["H", "DRO_FORMAT_VERSION", "approach_trajectory", "random_rigid_transforms", "augment", "write_dro",
           "load_dro", "iter_samples", "graspgen_dict", "write_graspgen"]


def to_prior_dataset(dro_dir: str | Path | list, out_dir: str | Path, *, heldout_every: int = 5, hand: str | None = None,
                     max_points: int = 1024, seed: int = 0) -> Path:
    """D_ro (``dro/<object>.npz``) -> the agent–object prior's dataset (:mod:`h2a_drake.priors.dataset`).

    One sample per verified grasp: the object's cloud in its body frame, the 16-pose approach τ^e and the
    grasp width, grouped by object (``train.balance_groups`` draws the objects equally often however many
    grasps each has). Every ``heldout_every``-th grasp of each object file is held out. The priors apply rigid
    augmentation themselves while training, so the stored augmentations are not expanded here.

    ``dro_dir`` may be a list of D_ro folders (say a second ``gen-grasps`` run with more candidates for an
    object whose grasps are rare): their files are read in the order given and an object's grasps from
    several folders form one group.
    """
    from h2a_drake.priors.dataset import write_dataset

    dirs = [Path(d) for d in (dro_dir if isinstance(dro_dir, (list, tuple)) else [dro_dir])]
    files = []
    for d in dirs:
        found = sorted((d / "dro").glob("*.npz")) if (d / "dro").is_dir() else sorted(d.glob("*.npz"))
        if not found:
            raise H2AError(f"{d}: no D_ro files (dro/<object>.npz)")
        files += found
    dro_dir = ",".join(str(d) for d in dirs)
    rng = np.random.default_rng(seed)
    samples, splits, sources = [], [], []
    hands = set()
    for f in files:
        data = load_dro(f)
        hands.add(data["meta"].get("hand"))
        P = np.asarray(data["P_A"], np.float32)
        if len(P) > max_points:
            P = P[rng.choice(len(P), max_points, replace=False)]
        for k, (X, w) in enumerate(zip(np.asarray(data["X_AE"]), np.asarray(data["width"]).reshape(-1))):
            samples.append({"P_A": P, "X_AE": X.astype(np.float64), "width": np.float64(w)})
            splits.append("heldout" if heldout_every and k % heldout_every == heldout_every - 1 else "train")
            sources.append(f.stem)
    if not samples:
        raise H2AError(f"{dro_dir}: the D_ro files hold no verified grasps")
    hands.discard(None)
    if hand is None:
        if len(hands) != 1:
            raise H2AError(f"{dro_dir}: grasps of several hands {sorted(hands)}; pass the one to export")
        (hand,) = hands
    elif hands and hands != {hand}:
        raise H2AError(f"{dro_dir}: grasps are for {sorted(hands)}, not {hand!r}")
    return write_dataset(out_dir, "agent_object", samples, splits, label="simulated-grasps", hand=hand,
                         meta={"source": str(dro_dir), "objects": sorted(set(sources))}, groups=sources)
