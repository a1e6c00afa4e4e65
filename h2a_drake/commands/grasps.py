"""``h2a gen-grasps``: robot-specific agent–object data (verified grasps, D_ro) for one hand."""

from __future__ import annotations

import argparse
import os
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("grasp-dataset", help="turn D_ro (gen-grasps output) into an agent-object prior dataset")
    p.add_argument("dro", type=Path, nargs="+", metavar="DRO_DIR",
                   help="gen-grasps output folder(s); an object's grasps from several folders are one group")
    p.add_argument("--out", type=Path, required=True, metavar="DIR")
    p.add_argument("--heldout-every", type=int, default=5)
    p.set_defaults(func=_run_grasp_dataset)
    from h2a_drake.grasping.generate import DEFAULT_OBJECTS

    p = subparsers.add_parser(
        "gen-grasps", help="sample grasps, verify them in Drake, write D_ro + GraspGen JSON (resumable)",
        description="Samples N grasp candidates per object (antipodal + handle grasps), verifies each in a Drake "
                    "simulation (approach, close, lift, shake), and writes OUT/dro/<object>.npz, "
                    "OUT/graspgen/<object>.json and OUT/manifest.json. Re-running the same command resumes.")
    p.add_argument("--hand", default="panda", help="hand kind: panda or wide (default panda)")
    p.add_argument("--objects", default=",".join(DEFAULT_OBJECTS),
                   help=f"comma-separated catalogue objects (default {','.join(DEFAULT_OBJECTS)})")
    p.add_argument("--n", type=int, default=100, help="candidates per object, each simulated (default 100)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: all cores)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    p.add_argument("--augment", type=int, default=0, help="rigid augmentations stored per object (default 0)")
    p.add_argument("--augment-rotation", choices=("so3", "yaw", "none"), default="so3")
    p.add_argument("--points", type=int, default=2048, help="points in each object cloud P_A (default 2048)")
    p.add_argument("--contact-model", choices=("point", "hydroelastic_with_fallback"), default="point")
    p.add_argument("--approach-open", choices=("contact", "full"), default="contact",
                   help="finger opening on the approach: contact width + 2 cm, or the hand's max width as the app's "
                        "Executor approaches (default contact)")
    p.add_argument("--chunk", type=int, default=8, help="candidates per resumable work unit (default 8)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from h2a_drake.grasping.generate import GenConfig, generate

    objects = tuple(o.strip() for o in args.objects.split(",") if o.strip())
    config = GenConfig(hand=args.hand, objects=objects, n=args.n, seed=args.seed, augment=args.augment,
                       augment_rotation=args.augment_rotation, points=args.points, chunk=args.chunk,
                       contact_model=args.contact_model, approach_open=args.approach_open)
    manifest = generate(config, args.out, jobs=args.jobs, progress=not args.quiet)
    for name, o in manifest["objects"].items():
        kinds = ", ".join(f"{k} {v['verified']}/{v['candidates']}" for k, v in o["by_kind"].items())
        fails = ", ".join(f"{k} {v}" for k, v in o["reasons"].items() if k != "ok" and v)
        print(f"{name}: {o['verified']}/{o['candidates']} verified ({100 * o['rate']:.0f}%; {kinds})"
              + (f"; failures: {fails}" if fails else ""))
    t = manifest["timing"]
    if t["verified_this_run"]:
        print(f"{t['verified_this_run']} candidates simulated in {t['verify_wall_s_this_run']:.1f} s on {t['jobs']} "
              f"job(s); D_ro in {args.out}/dro, manifest {args.out}/manifest.json")
    return 0


def _run_grasp_dataset(args) -> int:
    from h2a_drake.grasping.dataset import to_prior_dataset

    out = to_prior_dataset(list(args.dro), args.out, heldout_every=args.heldout_every)
    print(f"wrote agent-object prior dataset {out}")
    return 0
