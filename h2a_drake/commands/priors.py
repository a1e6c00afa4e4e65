"""Prior subcommands (paper §3 "Diffusion Trajectory Prior Training"): ``train``, ``eval-prior`` and
``synth-prior-data`` (a SYNTHETIC dataset in the prior-dataset format, for tests and demonstrations)."""

from __future__ import annotations

import argparse
from pathlib import Path

from h2a_drake.errors import H2AError


def register(subparsers: argparse._SubParsersAction) -> None:
    _register_train(subparsers)
    _register_eval_prior(subparsers)
    _register_synth(subparsers)


# ------------------------------------------------------------------------------------------------ train


def _register_train(subparsers) -> None:
    p = subparsers.add_parser(
        "train", help="train a diffusion trajectory prior from a YAML config",
        description="Trains a conditional DDPM prior (object_object or agent_object) on a prior dataset "
        "(see h2a_drake/priors/dataset.py). Writes OUT/prior.{safetensors,json} (EMA weights + config + data "
        "hash + this command) and OUT/latest.* (training state, for --resume) every checkpoint_every steps.")
    p.add_argument("config", type=Path, metavar="CONFIG.yaml")
    p.add_argument("--resume", action="store_true", help="continue the run in OUT (same config and data)")
    p.add_argument("--data", help="override the config's dataset folder")
    p.add_argument("--out", help="override the config's run folder")
    p.add_argument("--steps", type=int, help="override train.steps")
    p.add_argument("--device", choices=["auto", "cpu", "cuda"], help="override train.device")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config entry, e.g. --set augment.target_rotation=none (value parsed as YAML)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_train)


def _run_train(args: argparse.Namespace) -> int:
    import shlex

    import yaml

    from h2a_drake.priors.config import load_run_config
    from h2a_drake.priors.train import train

    overrides = {k: v for k, v in {"data": args.data, "out": args.out, "train.steps": args.steps,
                                   "train.device": args.device}.items() if v is not None}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise H2AError(f"--set expects KEY=VALUE, got {item!r}")
        try:
            overrides[key] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise H2AError(f"--set {key}: cannot parse {value!r}") from None
    cfg = load_run_config(args.config, overrides)
    words = ["h2a", "train", str(args.config)] + (["--resume"] if args.resume else [])
    for flag in ("data", "out", "steps", "device"):
        if getattr(args, flag) is not None:
            words += [f"--{flag}", str(getattr(args, flag))]
    for item in args.set:
        words += ["--set", item]
    command = " ".join(shlex.quote(w) for w in words)
    r = train(cfg, resume=args.resume, progress=not args.no_progress, command=command)
    hl = "n/a" if r.heldout_loss is None else f"{r.heldout_loss:.4f}"
    print(f"{r.out_dir / 'prior.safetensors'}: step {r.step}, held-out loss {hl}")
    return 0


# ------------------------------------------------------------------------------------------- eval-prior


def _register_eval_prior(subparsers) -> None:
    p = subparsers.add_parser(
        "eval-prior", help="min-of-16 final-pose error and ADE of a prior on held-out demonstrations",
        description="Samples K trajectories per held-out demonstration of DIR (split 'heldout') and reports the "
        "min-over-K final-pose error (translation, rotation), min-over-K average displacement error, and the "
        "fraction within 1 cm / 5 deg; optionally a JSON and a PNG of samples against data.")
    p.add_argument("checkpoint", type=Path, metavar="CHECKPOINT", help="prior .safetensors/.json or a run folder")
    p.add_argument("--data", type=Path, required=True, metavar="DIR")
    p.add_argument("--samples", type=int, default=16, help="K samples per demonstration (default 16)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--split", default="heldout", choices=["heldout", "train"])
    p.add_argument("--max-demos", type=int, help="evaluate on the first N demonstrations only")
    p.add_argument("--json", type=Path, metavar="OUT.json")
    p.add_argument("--png", type=Path, metavar="OUT.png")
    p.set_defaults(func=_run_eval_prior)


def _run_eval_prior(args: argparse.Namespace) -> int:
    from h2a_drake.io import write_json_atomic
    from h2a_drake.priors.evaluate import evaluate_checkpoint, plot_eval

    if args.samples < 1:
        raise H2AError("--samples must be >= 1")
    prior, res = evaluate_checkpoint(args.checkpoint, args.data, num_samples=args.samples, seed=args.seed,
                                     split=args.split, max_demos=args.max_demos)
    s = res.summary
    print(f"{args.checkpoint}: {s['num_demos']} {args.split} demos x {s['num_samples']} samples ({s['kind']})")
    print(f"  min-of-{s['num_samples']} final pose error  median {s['median_final_trans_m'] * 100:.2f} cm, "
          f"{s['median_final_rot_deg']:.2f} deg   (mean {s['mean_final_trans_m'] * 100:.2f} cm, {s['mean_final_rot_deg']:.2f} deg)")
    print(f"  min-of-{s['num_samples']} ADE               median {s['median_min_ade_m'] * 100:.2f} cm")
    print(f"  within 1 cm and 5 deg        {s['within_tol_frac'] * 100:.0f}% of demos")
    if "median_final_width_err_m" in s:
        print(f"  final width error            median {s['median_final_width_err_m'] * 1000:.1f} mm")
    if "reference_median_final_trans_m" in s:
        k = s["num_samples"]
        print(f"  the data against itself: {k} random training demos as the samples  median "
              f"{s['reference_median_final_trans_m'] * 100:.2f} cm, {s['reference_median_final_rot_deg']:.2f} deg "
              f"({s['reference_within_tol_frac'] * 100:.0f}% within); the nearest of all "
              f"{s['reference_num_train']}  {s['nearest_train_median_final_trans_m'] * 100:.2f} cm, "
              f"{s['nearest_train_median_final_rot_deg']:.2f} deg "
              f"({s['nearest_train_within_tol_frac'] * 100:.0f}% within)")
    if args.json:
        write_json_atomic(args.json, {"checkpoint": str(args.checkpoint), "data": str(args.data),
                                      "summary": s, "per_demo": res.per_demo})
    if args.png:
        plot_eval(args.png, res, title=Path(args.checkpoint).name)
    return 0


# ------------------------------------------------------------------------------------- synth-prior-data


def _register_synth(subparsers) -> None:
    p = subparsers.add_parser(
        "synth-prior-data", help="write a SYNTHETIC prior dataset (cup-over-bowl pours or cup grasps)",
        description="Writes DIR/manifest.json and one npz per demonstration, labelled 'synthetic'.")
    p.add_argument("out", type=Path, metavar="DIR")
    p.add_argument("--kind", required=True, choices=["object_object", "agent_object"])
    p.add_argument("--train", type=int, default=256, help="training demonstrations (default 256)")
    p.add_argument("--heldout", type=int, default=32, help="held-out demonstrations (default 32)")
    p.add_argument("--points", type=int, default=512, help="points per cloud (default 512)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_run_synth)


def _run_synth(args: argparse.Namespace) -> int:
    from h2a_drake.priors.dataset import make_synthetic_dataset

    if (args.out / "manifest.json").exists():
        raise H2AError(f"{args.out}: already holds a dataset")
    make_synthetic_dataset(args.out, args.kind, args.train, args.heldout, seed=args.seed, n_points=args.points)
    print(f"{args.out}: {args.train} train + {args.heldout} held-out SYNTHETIC {args.kind} demonstrations")
    return 0
