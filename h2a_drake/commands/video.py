"""Video-stage subcommands (paper §3 and appendix Alg. 1–2).

Each subcommand has a ``_register_<name>`` function adding its parser and a ``_run_<name>`` handler;
:func:`register` calls them all: ``fit-tracks``, ``extract``, ``make-demos``, ``dataset build``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from h2a_drake.errors import H2AError


def register(subparsers: argparse._SubParsersAction) -> None:
    _register_fit_tracks(subparsers)
    _register_extract(subparsers)
    _register_make_demos(subparsers)
    _register_dataset(subparsers)


# ------------------------------------------------------------------------------------------ fit-tracks


def _register_fit_tracks(subparsers: argparse._SubParsersAction) -> None:
    from h2a_drake.video.fitting import FitParams

    d = FitParams()
    p = subparsers.add_parser(
        "fit-tracks",
        help="fit raw and smoothed rigid tool motion to 3D point tracks (Alg. 1-2)",
        description="Reads TRACKS.npz (points (H,M,3) camera frame, visible (H,M) bool, X_WC (4,4)) and writes "
        "TRAJ.npz with X_W_raw, X_W_smooth (H,4,4): the world-frame rigid motion taking frame 0's tool "
        "points to frame t's, and inliers (H,M) bool (plus canonical (M,3) and pivot (3,)).",
    )
    p.add_argument("tracks", type=Path, metavar="TRACKS.npz")
    p.add_argument("--out", type=Path, required=True, metavar="TRAJ.npz")
    p.add_argument("--lambda-r", type=float, default=d.lambda_r, help=f"rotation smoothness (default {d.lambda_r})")
    p.add_argument("--lambda-t", type=float, default=d.lambda_t, help=f"translation smoothness (default {d.lambda_t})")
    p.add_argument("--threshold", type=float, default=d.threshold, help=f"RANSAC inlier threshold in metres (default {d.threshold})")
    p.add_argument("--adaptive-k", type=float, default=d.adaptive_k,
                   help=f"widen a frame's threshold to k x lower-quartile residual; 0 = fixed (default {d.adaptive_k})")
    p.add_argument("--n-iter", type=int, default=d.n_iter, help=f"RANSAC hypotheses per frame (default {d.n_iter})")
    p.add_argument("--sample-size", type=int, default=d.sample_size, help=f"points per hypothesis (default {d.sample_size})")
    p.add_argument("--seed", type=int, default=d.seed, help="RANSAC seed")
    p.add_argument("--plot", type=Path, metavar="PNG", help="also write a PNG of raw vs smoothed motion")
    p.set_defaults(func=_run_fit_tracks)


def _run_fit_tracks(args: argparse.Namespace) -> int:
    import numpy as np

    from h2a_drake.io import save_npz_atomic
    from h2a_drake.video.fitting import FitParams, fit_tracks
    from h2a_drake.video.formats import load_tracks_npz

    if args.lambda_r < 0 or args.lambda_t < 0:
        raise H2AError("--lambda-r and --lambda-t must be >= 0")
    if not args.threshold > 0:
        raise H2AError("--threshold must be > 0 (metres)")
    if args.n_iter < 1 or args.sample_size < 3:
        raise H2AError("--n-iter must be >= 1 and --sample-size >= 3")
    tracks = load_tracks_npz(args.tracks)
    params = FitParams(threshold=args.threshold, n_iter=args.n_iter, sample_size=args.sample_size,
                       lambda_r=args.lambda_r, lambda_t=args.lambda_t, adaptive_k=args.adaptive_k, seed=args.seed)
    try:
        fit = fit_tracks(tracks.points, tracks.visible, tracks.X_WC, params)
    except H2AError as e:
        raise H2AError(f"{args.tracks}: {e}") from None
    save_npz_atomic(args.out, X_W_raw=fit.X_W_raw, X_W_smooth=fit.X_W_smooth, inliers=fit.inliers,
                    canonical=fit.canonical, pivot=fit.pivot)
    if args.plot is not None:
        from h2a_drake.video.plotting import plot_fit

        plot_fit(args.plot, fit.X_W_raw, fit.X_W_smooth, point=fit.pivot, title=f"fit-tracks: {args.tracks.name}")
    H, M = fit.inliers.shape
    print(f"{args.out}: {H} frames, {M} tracks, median inliers/frame {int(np.median(fit.inliers.sum(1)))}")
    return 0


# --------------------------------------------------------------------------------------------- extract


def _register_extract(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "extract",
        help="RGB-D recording + tool/target prompts -> object-object trajectory X_BA (paper §3)",
        description="Segments tool and target from their first-frame prompts, tracks points in the tool mask, "
        "fits the rigid tool motion (Alg. 1-2), expresses it in the target frame and trims it to the "
        "interaction. RECORDING is an .mcap file or a folder (rgb/, depth/, camera.json). TRAJ.npz holds P_A, "
        "P_B (object clouds in their own frames), X_BA (H',4,4), frames (kept frame indices) and diagnostics.",
    )
    p.add_argument("recording", type=Path, metavar="RECORDING")
    p.add_argument("--tool", required=True, metavar="PROMPT", help="box:x0,y0,x1,y1 or point:x,y (first frame, pixels)")
    p.add_argument("--target", required=True, metavar="PROMPT", help="box:x0,y0,x1,y1 or point:x,y")
    p.add_argument("--out", type=Path, required=True, metavar="TRAJ.npz")
    p.add_argument("--trim-threshold", type=float, default=None, metavar="M",
                   help="interaction trim distance in metres (default: the scenario's task_params.trim_threshold_m "
                   "for the recording's task/variant metadata, else 0.18)")
    p.add_argument("--trim-end-still", type=float, default=None, metavar="S",
                   help="end the interaction at the last still window of S seconds, cutting a retreat (default: "
                        "the scenario's task_params.trim_end_still_s; 0: the last frame)")
    p.add_argument("--plot", type=Path, metavar="PNG", help="also write raw vs smoothed motion")
    p.add_argument("--replay", type=Path, metavar="HTML", help="also write a Meshcat replay (static HTML)")
    p.set_defaults(func=_run_extract)


def _run_extract(args: argparse.Namespace) -> int:
    from h2a_drake.video.extract import ExtractParams, extract, save_extraction
    from h2a_drake.video.segmentation import parse_prompt

    if args.trim_threshold is not None and not args.trim_threshold > 0:
        raise H2AError("--trim-threshold must be > 0 (metres)")
    if args.trim_end_still is not None and not args.trim_end_still >= 0:
        raise H2AError("--trim-end-still must be >= 0 (seconds)")
    tool, target = parse_prompt(args.tool), parse_prompt(args.target)
    ex = extract(args.recording, tool, target, ExtractParams(trim_threshold_m=args.trim_threshold,
                                                      trim_end_still_s=args.trim_end_still))
    save_extraction(args.out, ex, source=str(args.recording))
    if args.plot is not None:
        from h2a_drake.video.replay import write_plot

        write_plot(args.plot, ex, title=f"extract: {args.recording.name}")
    if args.replay is not None:
        from h2a_drake.video.replay import write_replay

        write_replay(args.replay, ex)
    H = ex.fit.X_W_smooth.shape[0]
    print(f"{args.out}: kept frames {ex.frames[0]}..{ex.frames[-1]} of {H} (trim {ex.trim_threshold_m:.2f} m), "
          f"{ex.visible.shape[1]} tracks, {ex.timings['total_s']:.1f} s")
    return 0


# ------------------------------------------------------------------------------------------ make-demos


def _register_make_demos(subparsers: argparse._SubParsersAction) -> None:
    from h2a_drake.video.demos import DEMO_LAYOUT_OFFSET, DemoParams

    d = DemoParams()
    p = subparsers.add_parser(
        "make-demos",
        help="render SYNTHETIC RGB-D human demonstrations (MCAP) with Drake's VTK renderer",
        description="Writes synthetic_<task>_<variant>_<seed>.mcap per demo with a .prompt.json (first-frame "
        "boxes, the 'user prompt') and a .gt.npz (ground truth, never read by extraction), plus manifest.json. "
        "Everything is labelled synthetic.",
    )
    p.add_argument("--task", required=True)
    p.add_argument("--variants", required=True, metavar="S1,S2", help="comma-separated scenario names")
    p.add_argument("--n", type=int, required=True, help="demos per variant")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--seed", type=int, default=0, help="first seed (demo k of a variant uses seed+k)")
    p.add_argument("--frames", type=int, default=d.n_frames, help=f"frames per demo (default {d.n_frames})")
    p.add_argument("--fps", type=float, default=d.fps)
    p.add_argument("--size", default=f"{d.width}x{d.height}", metavar="WxH")
    p.add_argument("--scenarios", type=Path, default=None, help="scenarios YAML (default diagrams/<task>.scenarios.yaml)")
    p.add_argument("--phase", default=None, help="object-object skeleton phase to demonstrate (default: the first)")
    p.add_argument("--layout-offset", type=int, default=DEMO_LAYOUT_OFFSET, metavar="N",
                   help=f"demo k lays the objects out as trial k+N would (default {DEMO_LAYOUT_OFFSET}: no demo "
                        "shares a layout with an evaluated trial; 0 reproduces the demos of the priors shipped "
                        "before session 7)")
    p.set_defaults(func=_run_make_demos)


def _run_make_demos(args: argparse.Namespace) -> int:
    import dataclasses

    from h2a_drake.video.demos import DemoParams, make_demos

    variants = [v for v in args.variants.split(",") if v]
    if not variants or args.n < 1 or args.frames < 10 or args.fps <= 0:
        raise H2AError("make-demos needs --variants S1[,S2...], --n >= 1, --frames >= 10 and --fps > 0")
    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
    except ValueError:
        raise H2AError(f"--size must be WxH, got {args.size!r}") from None
    if args.layout_offset < 0:
        raise H2AError(f"--layout-offset must be >= 0, got {args.layout_offset}")
    params = dataclasses.replace(DemoParams(), n_frames=args.frames, fps=args.fps, width=w, height=h,
                                 focal=615.0 * w / 640.0, layout_offset=args.layout_offset)
    entries = make_demos(args.task, variants, args.n, args.out, params, args.seed, args.scenarios, args.phase)
    print(f"{args.out}: {len(entries)} synthetic demos ({', '.join(e['recording'] for e in entries)})")
    return 0


# --------------------------------------------------------------------------------------------- dataset


def _register_dataset(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("dataset", help="build the object-object dataset D_os from recordings")
    sub = p.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    b = sub.add_parser(
        "build",
        help="extract every recording in DIR (prompts from <stem>.prompt.json) into DATASET",
        description="Runs extraction on each *.mcap / recording folder under DIR, one process per core, and "
        "writes DATASET/<stem>.npz (P_A, P_B, X_BA, frames) and DATASET/manifest.json (source, task, variant, "
        "frames kept; failures with their error line). Exits 1 if any recording failed.",
    )
    b.add_argument("dir", type=Path, metavar="DIR")
    b.add_argument("--out", type=Path, required=True, metavar="DATASET")
    b.add_argument("--jobs", type=int, default=None, help="worker processes (default: one per core)")
    b.add_argument("--trim-threshold", type=float, default=None, metavar="M")
    b.set_defaults(func=_run_dataset_build)


def _run_dataset_build(args: argparse.Namespace) -> int:
    import sys

    from h2a_drake.video.dataset import build_dataset

    if args.jobs is not None and args.jobs < 1:
        raise H2AError("--jobs must be >= 1")
    manifest = build_dataset(args.dir, args.out, args.jobs, args.trim_threshold)
    for f in manifest["meta"]["failed"]:
        print(f"error: {f['error']}", file=sys.stderr)
    n_ok, n_failed = len(manifest["samples"]), len(manifest["meta"]["failed"])
    print(f"{args.out}: {n_ok} trajectories, {n_failed} failed")
    return 1 if manifest["meta"]["failed"] else 0
