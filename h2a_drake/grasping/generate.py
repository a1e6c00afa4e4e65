"""``h2a gen-grasps``: sample, verify in parallel, resume, and write D_ro (format: :mod:`.dataset`).

Work is split into (object, chunk) tasks that worker processes run (spawned, so each imports pydrake
once). Every finished chunk is a small JSON under ``OUT/work/<object>/`` written atomically, so an
interrupted run continues where it stopped when the same command is run again; the candidates of an object
are drawn once (deterministically from the seed) and stored in ``OUT/work/<object>/candidates.npz``.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from h2a_drake.errors import H2AError
from h2a_drake.io import save_npz_atomic, write_json_atomic

DEFAULT_OBJECTS = ("cup", "cup_tall", "cup_handle", "mug", "bowl")
APPROACH_OPEN = ("contact", "full")


@dataclass(frozen=True)
class GenConfig:
    """What determines the data (a resumed run must use the same)."""

    hand: str = "panda"
    objects: tuple[str, ...] = DEFAULT_OBJECTS
    n: int = 100  # candidates per object (each is simulated)
    seed: int = 0
    augment: int = 0  # rigid augmentations stored per object
    augment_rotation: str = "so3"
    points: int = 2048  # P_A size
    chunk: int = 8
    contact_model: str = "point"
    approach_distance: float = 0.08
    handle_fraction: float = 0.3
    #: the fingers' opening on the approach, in sampling (clearance) and in simulation: ``contact`` = the
    #: contact width plus 1 cm a side (the sampler's ``open_margin``); ``full`` = the hand's max width, as the
    #: app's Executor approaches every grasp (a cup's rim pinch, fine at 2.4 cm, puts the inner finger into the
    #: far wall at 8 cm).
    approach_open: str = "contact"

    def validate(self) -> None:
        from h2a_drake.assets.objects import object_info
        from h2a_drake.grasping.hands import get_hand

        get_hand(self.hand)
        if not self.objects:
            raise H2AError("gen-grasps: no objects given")
        for name in self.objects:
            object_info(name)
        for key in ("n", "points", "chunk"):
            if int(getattr(self, key)) < 1:
                raise H2AError(f"gen-grasps: --{key} must be a positive integer, got {getattr(self, key)}")
        if self.augment < 0:
            raise H2AError(f"gen-grasps: --augment must be >= 0, got {self.augment}")
        if self.approach_open not in APPROACH_OPEN:
            raise H2AError(f"gen-grasps: --approach-open must be one of {', '.join(APPROACH_OPEN)}, "
                           f"got {self.approach_open!r}")
        if self.contact_model not in ("point", "hydroelastic_with_fallback"):
            raise H2AError(f"gen-grasps: contact model must be point or hydroelastic_with_fallback, "
                           f"got {self.contact_model!r}")

    def identity(self) -> dict:
        return dataclasses.asdict(self) | {"objects": list(self.objects)}


def _object_seed(config: GenConfig, name: str) -> int:
    return config.seed * 1000003 + sum(ord(c) * 31**i for i, c in enumerate(name)) % 999983


def _candidates_path(out: Path, name: str) -> Path:
    return out / "work" / name / "candidates.npz"


def _chunk_path(out: Path, name: str, chunk: int) -> Path:
    return out / "work" / name / f"chunk_{chunk:05d}.json"


def _sample_task(args) -> tuple[str, int]:
    out, config, name = args
    from h2a_drake.grasping.hands import get_hand
    from h2a_drake.grasping.sampling import SamplerParams, sample_object_grasps

    hand = get_hand(config.hand)
    params = SamplerParams(approach_distance=config.approach_distance)
    if config.approach_open == "full":  # width_open = min(max_width, width + 2·margin) = max_width
        params = dataclasses.replace(params, open_margin=hand.max_width)
    g = sample_object_grasps(name, hand, config.n, _object_seed(config, name), params,
                             handle_fraction=config.handle_fraction)
    save_npz_atomic(_candidates_path(out, name), X_AE=g.X_AE, width=g.width, width_open=g.width_open,
                    contacts=g.contacts, normals=g.normals, kind=g.kind)
    return name, len(g)


def _verify_task(args) -> tuple[str, int, int]:
    out, config, name, chunk, lo, hi = args
    from h2a_drake.grasping.hands import get_hand
    from h2a_drake.grasping.verify import VerifyParams, verify_grasp

    hand = get_hand(config.hand)
    params = VerifyParams(contact_model=config.contact_model, approach_distance=config.approach_distance)
    with np.load(_candidates_path(out, name)) as f:
        X, w, wo = f["X_AE"][lo:hi], f["width"][lo:hi], f["width_open"][lo:hi]
    rows = []
    for i in range(len(w)):
        r = verify_grasp(name, hand, X[i], float(w[i]), float(wo[i]), params)
        rows.append({"index": lo + i, **r.as_dict()})
    write_json_atomic(_chunk_path(out, name, chunk), rows)
    return name, chunk, len(rows)


def _load_candidates(out: Path, name: str) -> dict:
    with np.load(_candidates_path(out, name)) as f:
        return {k: f[k] for k in f.files}


def generate(config: GenConfig, out: str | Path, jobs: int = 1, progress: bool = True) -> dict:
    """Runs (or resumes) the whole pipeline into ``out``; returns the manifest dict."""
    from h2a_drake.grasping.dataset import DRO_FORMAT_VERSION

    config.validate()
    out = Path(out)
    jobs = max(1, int(jobs))
    stamp = out / "work" / "config.json"
    if stamp.is_file():
        try:
            previous = json.loads(stamp.read_text())
        except ValueError:
            previous = None
        if previous != config.identity():
            raise H2AError(f"{out} holds a run with other settings ({stamp}); use another --out or delete it")
    else:
        write_json_atomic(stamp, config.identity())
    t0 = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")
    pool = ctx.Pool(jobs) if jobs > 1 else None
    try:
        todo = [(out, config, name) for name in config.objects if not _candidates_path(out, name).is_file()]
        if todo:
            _log(progress, f"sampling candidates on {len(todo)} object(s)")
            for _ in (pool.imap_unordered(_sample_task, todo) if pool else map(_sample_task, todo)):
                pass
        tasks, done = [], 0
        for name in config.objects:
            k = len(np.load(_candidates_path(out, name))["width"])
            for c, lo in enumerate(range(0, k, config.chunk)):
                hi = min(k, lo + config.chunk)
                if _chunk_path(out, name, c).is_file():
                    done += hi - lo
                else:
                    tasks.append((out, config, name, c, lo, hi))
        total = done + sum(t[5] - t[4] for t in tasks)
        bar = _progress_bar(progress, total, done)
        t_sim = time.perf_counter()
        for _, _, n_done in (pool.imap_unordered(_verify_task, tasks) if pool else map(_verify_task, tasks)):
            if bar is not None:
                bar.update(n_done)
        if bar is not None:
            bar.close()
        verify_wall = time.perf_counter() - t_sim
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    manifest = _assemble(out, config)
    manifest["timing"] = {"wall_s": time.perf_counter() - t0, "verify_wall_s_this_run": verify_wall,
                          "verified_this_run": sum(t[5] - t[4] for t in tasks), "jobs": jobs}
    manifest["format"], manifest["version"] = "h2a-dro", DRO_FORMAT_VERSION
    write_json_atomic(out / "manifest.json", manifest)
    return manifest


def _assemble(out: Path, config: GenConfig) -> dict:
    from h2a_drake.assets.objects import sample_points
    from h2a_drake.grasping.dataset import H, approach_trajectory, random_rigid_transforms, write_dro, write_graspgen
    from h2a_drake.grasping.hands import get_hand
    from h2a_drake.grasping.sampling import KIND_NAMES
    from h2a_drake.grasping.verify import REASONS

    hand = get_hand(config.hand)
    objects = {}
    for name in config.objects:
        cand = _load_candidates(out, name)
        k = len(cand["width"])
        rows = []
        for c in range(0, (k + config.chunk - 1) // config.chunk):
            rows += json.loads(_chunk_path(out, name, c).read_text())
        rows.sort(key=lambda r: r["index"])
        success = np.array([r["success"] for r in rows], bool)
        reasons = {reason: int(sum(r["reason"] == reason for r in rows)) for reason in REASONS}
        by_kind = {}
        for code, kname in KIND_NAMES.items():
            m = cand["kind"] == code
            if m.any():
                by_kind[kname] = {"candidates": int(m.sum()), "verified": int(success[m].sum()),
                                  "rate": float(success[m].mean())}
        pos = np.flatnonzero(success)
        seed = _object_seed(config, name)
        rng = np.random.default_rng(seed + 17)
        T_aug = random_rigid_transforms(config.augment, rng, rotation=config.augment_rotation) if config.augment \
            else None
        meta = {"object": name, "hand": config.hand, "approach_distance": config.approach_distance, "seed": seed,
                "units": "m", "frames": "A = object body frame (bottom centre, +z up); E = TCP (+z approach, "
                "+y closing)", "tau_e": f"{H} poses, pre-grasp (h=0) to grasp (h={H - 1})"}
        write_dro(out / "dro" / f"{name}.npz", P_A=sample_points(name, config.points, seed=seed),
                  X_AE=approach_trajectory(cand["X_AE"][pos], config.approach_distance),
                  width=cand["width"][pos], width_open=cand["width_open"][pos], kind=cand["kind"][pos],
                  candidate=pos, meta=meta, T_aug=T_aug)
        write_graspgen(out / "graspgen" / f"{name}.json", f"{name}/{name}.obj", cand["X_AE"], success,
                       hand.X_EBase, gripper=config.hand, object_name=name,
                       object_root="models/generated/objects", reasons=[r["reason"] for r in rows])
        objects[name] = {
            "candidates": k, "verified": int(success.sum()), "rate": float(success.mean()) if k else 0.0,
            "reasons": reasons, "by_kind": by_kind, "dro": f"dro/{name}.npz", "graspgen": f"graspgen/{name}.json",
            "sim_wall_s": float(sum(r["wall_time"] for r in rows)),
        }
    return {"hand": config.hand, "objects": objects, "params": config.identity(),
            "conventions": {"X_AE": "TCP pose in the object frame (4x4)", "width": "metres between contacts",
                            "graspgen_transforms": "gripper base link pose in the object frame"}}


def _log(progress: bool, text: str) -> None:
    if progress:
        import sys

        print(text, file=sys.stderr, flush=True)


def _progress_bar(progress: bool, total: int, initial: int):
    if not progress:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit="grasp", desc="verifying", smoothing=0.1)


__all__ = ["GenConfig", "generate", "DEFAULT_OBJECTS"]
