"""Grasp prior quality: ``python -m benchmarks.bench_grasp_prior [PRIOR ...] [--samples N] [--seed S] [--verify K]``.

For every object of the agent–object prior's catalogue, the prior is conditioned on the object's surface
cloud (2048 points sampled from its model, body frame, as its grasps were recorded) and samples N grasps.
Each sampled final TCP pose is judged by the steering's own grasp term on a denser cloud of the same
surface (:func:`h2a_drake.steering.compose.grasp_contact_quality`: both pads on the object, on its apex,
inside the friction cone). Printed per object: the share of samples whose hold quality exceeds 0.8, and
the median quality. Steering picks among such samples, so the share bounds how often it can find a grasp
that holds. Default: the shipped Panda prior; pass several folders to compare them side by side.

``--verify K`` also simulates the first K samples per object in Drake (:func:`h2a_drake.grasping.verify.
verify_grasp`: approach with the fingers fully open, as the app's Executor does, close to the contact width the
term sees, lift, shake) and prints the share that holds: the ground truth the term approximates.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from h2a_drake.paths import REPO_ROOT

OBJECTS = ("bowl", "bowl_wide", "cup", "cup_tall", "cup_handle", "mug", "cookie_box")


def grasp_quality(prior_dir: str, objects=OBJECTS, samples: int = 128, seed: int = 0, verify: int = 0) -> dict:
    """object -> (share of samples with hold quality > 0.8, median quality, share of the first ``verify``
    samples that hold in simulation or nan)."""
    from h2a_drake.assets.objects import sample_points
    from h2a_drake.priors.checkpoint import load_prior
    from h2a_drake.steering.compose import GraspTermParams, _grasp_hand, contact_width, grasp_contact_quality

    prior = load_prior(prior_dir, kind="agent_object")
    hand = _grasp_hand(prior.cfg.hand or "panda")
    params = GraspTermParams(hand=prior.cfg.hand or "panda")
    out = {}
    for obj in objects:
        cond = sample_points(obj, 2048, seed=seed)
        judge = sample_points(obj, 6000, seed=seed + 1)
        s = prior.sample({"P_A": cond}, samples, generator=torch.Generator().manual_seed(seed))
        X = np.asarray(s.poses)[:, -1]
        R, p = X[:, :3, :3], X[:, :3, 3]
        P_E = np.einsum("mji,nj->mni", R, judge) - np.einsum("mji,mj->mi", R, p)[:, None]
        q = grasp_contact_quality(P_E, hand, hand.max_width, params)
        held = float("nan")
        if verify:
            from h2a_drake.grasping.verify import verify_grasp

            width = contact_width(P_E, hand, hand.max_width)
            ok = []
            for i in range(min(verify, samples)):
                X_i = X[i].copy()
                U, _, Vt = np.linalg.svd(X_i[:3, :3])
                X_i[:3, :3] = U @ Vt  # the sampled rotation, re-orthonormalised
                ok.append(verify_grasp(obj, hand, X_i, float(width[i]), hand.max_width).success)
            held = float(np.mean(ok))
        out[obj] = (float(np.mean(q > 0.8)), float(np.median(q)), held)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("priors", nargs="*", default=[str(REPO_ROOT / "models" / "priors" / "panda_agent_object")])
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--verify", type=int, default=0, metavar="K",
                    help="also simulate the first K samples per object in Drake (about 0.3 s each)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    print("| prior | " + " | ".join(OBJECTS) + " |")
    print("|---" * (len(OBJECTS) + 1) + "|")
    from h2a_drake.errors import H2AError

    for path in args.priors:
        try:
            r = grasp_quality(path, samples=args.samples, seed=args.seed, verify=args.verify)
        except H2AError as e:
            print(f"bench_grasp_prior: {e}", file=sys.stderr)
            return 2
        cells = [f"{r[o][0]:.2f} ({r[o][1]:.2f})" + (f" sim {r[o][2]:.2f}" if args.verify else "") for o in OBJECTS]
        print(f"| {path} | " + " | ".join(cells) + " |")
    print("cells: share of sampled grasps whose hold quality > 0.8 (median quality)"
          + (f"; sim: share of the first {args.verify} that hold in Drake, approached fully open" if args.verify else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
