"""``h2a dataset build DIR --out DATASET``: extraction over every recording in a folder -> D_os.

A recording is an ``*.mcap`` file or a folder with ``camera.json``; its prompts come from the sidecar
``<stem>.prompt.json`` (``{"tool": "box:...", "target": "box:..."}``; make-demos writes them from the
first frame's render labels; a user writes them for real videos). Ground-truth files (``*.gt.npz``) are
never opened. One worker process per core (``--jobs``), a progress bar.

DATASET layout (D_os = {(P_A, P_B, X_BA trajectory)}):
    ``DATASET/<stem>.npz`` with ``P_A`` (N,3), ``P_B`` (N,3), ``X_BA`` (H',4,4), ``frames`` (H',) and the
    rest of :meth:`Extraction.arrays`; ``DATASET/manifest.json`` with one entry per recording: source,
    file, task, variant, synthetic, frames kept (first, last, count) and the trim threshold; recordings
    that failed are listed under ``failed`` with their one-line error.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from h2a_drake.errors import H2AError
from h2a_drake.io import write_json_atomic


def find_recordings(root: str | os.PathLike) -> list[Path]:
    root = Path(root)
    if not root.is_dir():
        raise H2AError(f"dataset build: {root} is not a folder")
    found = sorted(p for p in root.rglob("*.mcap") if not p.name.startswith("."))
    found += sorted(p.parent for p in root.rglob("camera.json"))
    return found


def prompt_file(recording: Path) -> Path:
    stem = recording.name[: -len(".mcap")] if recording.suffix == ".mcap" else recording.name
    return recording.parent / f"{stem}.prompt.json"


def _one(recording: str, out_dir: str, trim: float | None) -> dict:
    """Worker: extracts one recording and writes ``<stem>.npz``. Returns a manifest entry or an error."""
    from h2a_drake.video.extract import ExtractParams, extract, save_extraction

    rec = Path(recording)
    stem = rec.stem if rec.suffix == ".mcap" else rec.name
    try:
        pf = prompt_file(rec)
        try:
            prompts = json.loads(pf.read_text())
            tool, target = prompts["tool"], prompts["target"]
        except FileNotFoundError:
            raise H2AError(f"{rec}: no prompt file {pf.name} (tool/target boxes or points)") from None
        except (ValueError, KeyError, TypeError) as e:
            raise H2AError(f"{pf}: needs JSON with 'tool' and 'target' prompts ({e})") from None
        ex = extract(rec, tool, target, ExtractParams(trim_threshold_m=trim))
        out = Path(out_dir) / f"{stem}.npz"
        save_extraction(out, ex, source=str(rec))
        meta = ex.metadata
        return {"source": str(rec), "file": out.name, "task": meta.get("task", ""), "variant": meta.get("variant", ""),
                "synthetic": str(meta.get("synthetic", "")).lower() == "true",
                "frames_kept": {"first": int(ex.frames[0]), "last": int(ex.frames[-1]), "count": int(len(ex.frames))},
                "frames_total": int(ex.fit.X_W_smooth.shape[0]), "trim_threshold_m": ex.trim_threshold_m,
                "prompts": {"tool": str(tool), "target": str(target)}, "seconds": round(ex.timings["total_s"], 2)}
    except H2AError as e:
        return {"source": str(rec), "error": str(e)}


def build_dataset(root: str | os.PathLike, out_dir: str | os.PathLike, jobs: int | None = None,
                  trim_threshold_m: float | None = None, show_progress: bool = True, heldout_every: int = 5) -> dict:
    """Runs extraction on every recording under ``root`` into ``out_dir``; returns the manifest."""
    from tqdm import tqdm

    recs = find_recordings(root)
    if not recs:
        raise H2AError(f"dataset build: no recordings (*.mcap or folders with camera.json) under {root}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(recs)))
    results = []
    with tqdm(total=len(recs), unit="recording", desc="dataset build", disable=not show_progress) as bar:
        if jobs == 1:
            for r in recs:
                results.append(_one(str(r), str(out_dir), trim_threshold_m))
                bar.update(1)
        else:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                futures = [pool.submit(_one, str(r), str(out_dir), trim_threshold_m) for r in recs]
                for fut in as_completed(futures):
                    results.append(fut.result())
                    bar.update(1)
    ok = sorted((r for r in results if "error" not in r), key=lambda r: r["source"])
    failed = sorted((r for r in results if "error" in r), key=lambda r: r["source"])
    if not ok:
        raise H2AError(f"dataset build: every recording under {root} failed; first: {failed[0]['error']}")
    synthetic = all(r["synthetic"] for r in ok)
    # The priors' dataset format (h2a_drake.priors.dataset): every `heldout_every`-th demo is held out.
    samples = [{"file": Path(r["file"]).name, "split": "heldout" if heldout_every and i % heldout_every == heldout_every - 1
                else "train"} for i, r in enumerate(ok)]
    from h2a_drake.video.fitting import CLOUD_FRAME

    manifest = {"format": "h2a-prior-dataset", "version": 1, "kind": "object_object", "hand": None,
                "label": "synthetic-extracted" if synthetic else "extracted", "samples": samples,
                "cloud_frame": CLOUD_FRAME,
                "meta": {"dataset": "D_os: object-object trajectories (P_A, P_B, X_BA) extracted from RGB-D video",
                         "root": str(root), "synthetic": synthetic, "entries": ok, "failed": failed}}
    write_json_atomic(out_dir / "manifest.json", manifest)
    return manifest
