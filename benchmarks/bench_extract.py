"""Extraction on the project's SYNTHETIC demos against their ground truth, and its speed.

    python -m benchmarks.bench_extract [--task pour_in_bowl] [--variants S1,S2] [--n 1] [--dir DIR]
    python -m benchmarks.bench_extract --dataset data/priors/pour_in_bowl_pour


Renders the demos with ``make-demos`` into DIR (kept; re-used when present), extracts each one from its
recording and prompt only (the ground truth is read afterwards, for scoring), and prints per demo and
overall: median / 90th-percentile rotation error (deg) and translation error (mm, at the tool centroid)
of the fitted motion X_W(h) against the true one, over all frames and over the trimmed interaction, and
the extraction time, and the rotation error at the interaction's last kept frame (the pose a prior learns
to end at). ``--dataset`` scores an already built dataset (``h2a dataset build``) against the ground truth
next to each entry's source recording instead of extracting again (no timings). Targets: median rotation <= 2 deg, translation <= 5 mm, <= 20 s per 150-frame
640x480 recording.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from h2a_drake.video.demos import DemoParams, demo_stem, make_demos
from h2a_drake.video.extract import extract
from h2a_drake.video.geometry import invert_transforms, pose_errors


def _score(stem: str, X_W_smooth: np.ndarray, X_WA0: np.ndarray, frames: np.ndarray, gt_file: Path,
           seconds: float | None) -> tuple:
    gt = np.load(gt_file)  # scoring only, after extraction
    motion = gt["X_WA"] @ invert_transforms(gt["X_WA"][0])
    rot, tr = pose_errors(X_W_smooth, motion, X_WA0[:3, 3])
    k_ = np.asarray(frames)
    took = "" if seconds is None else f" | {seconds:.1f} s"
    print(f"{stem}: all frames rot median {np.median(rot):.2f} p90 {np.percentile(rot, 90):.2f} deg, "
          f"trans median {1e3 * np.median(tr):.1f} p90 {1e3 * np.percentile(tr, 90):.1f} mm | "
          f"interaction ({len(k_)}/{len(rot)} frames) rot {np.median(rot[k_]):.2f} deg, "
          f"trans {1e3 * np.median(tr[k_]):.1f} mm, final {rot[k_[-1]]:.2f} deg{took}")
    return stem, rot, tr, rot[k_], tr[k_], seconds, rot[k_[-1]]


def _score_dataset(folder: Path) -> list:
    manifest = json.loads((folder / "manifest.json").read_text())
    rows = []
    for e in manifest["meta"]["entries"]:
        src = Path(e["source"])
        gt_file = src.with_name(src.name.removesuffix(".mcap") + ".gt.npz")
        if not gt_file.is_file():
            print(f"{e['file']}: no ground truth next to {src}, skipped")
            continue
        d = np.load(folder / e["file"])
        rows.append(_score(e["file"].removesuffix(".npz"), d["X_W_smooth"], d["X_WA0"], d["frames"], gt_file, None))
    if not rows:
        raise SystemExit(f"{folder}: no entry with a ground-truth file (.gt.npz) beside its recording")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="pour_in_bowl")
    ap.add_argument("--variants", default="S1,S2")
    ap.add_argument("--n", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dir", type=Path, default=Path("/tmp/h2a_bench_extract"))
    ap.add_argument("--dataset", type=Path, help="score this built dataset instead of extracting")
    args = ap.parse_args(argv)
    rows = _score_dataset(args.dataset) if args.dataset else _run(args)
    rot = np.concatenate([r[1] for r in rows])
    tr = np.concatenate([r[2] for r in rows])
    rk = np.concatenate([r[3] for r in rows])
    tk = np.concatenate([r[4] for r in rows])
    final = np.array([r[6] for r in rows])
    times = [r[5] for r in rows if r[5] is not None]
    took = (f"; time per recording median {np.median(times):.1f} s, max {max(times):.1f} s (target <= 20 s)"
            if times else "")
    print(f"OVERALL ({len(rows)} synthetic demos): rotation median {np.median(rot):.2f} deg (target <= 2), "
          f"translation median {1e3 * np.median(tr):.1f} mm (target <= 5); interaction only: "
          f"{np.median(rk):.2f} deg, {1e3 * np.median(tk):.1f} mm; final kept frame {np.median(final):.2f} deg "
          f"median, {final.max():.2f} max{took}")
    return 0


def _run(args) -> list:
    variants = args.variants.split(",")
    todo = [v for v in variants for k in range(args.n)
            if not (args.dir / f"{demo_stem(args.task, v, args.seed + k)}.mcap").exists()]
    if todo:
        for v in sorted(set(todo)):
            make_demos(args.task, [v], args.n, args.dir, DemoParams(), seed=args.seed)
    rows = []
    for v in variants:
        for k in range(args.n):
            stem = demo_stem(args.task, v, args.seed + k)
            prompt = json.loads((args.dir / f"{stem}.prompt.json").read_text())
            t0 = time.perf_counter()
            ex = extract(args.dir / f"{stem}.mcap", prompt["tool"], prompt["target"])
            dt = time.perf_counter() - t0
            rows.append(_score(stem, ex.fit.X_W_smooth, ex.X_WA0, ex.frames, args.dir / f"{stem}.gt.npz", dt))
    return rows


if __name__ == "__main__":
    raise SystemExit(main())
