"""Grasp prior quality: ``python -m benchmarks.bench_grasp_prior [PRIOR ...] [--samples N] [--seed S]``.

For every object of the agent–object prior's catalogue, the prior is conditioned on the object's surface
cloud (2048 points sampled from its model, body frame, as its grasps were recorded) and samples N grasps.
Each sampled final TCP pose is judged by the steering's own grasp term on a denser cloud of the same
surface (:func:`h2a_drake.steering.compose.grasp_contact_quality`: both pads on the object, on its apex,
inside the friction cone). Printed per object: the share of samples whose hold quality exceeds 0.8, and
the median quality. Steering picks among such samples, so the share bounds how often it can find a grasp
that holds. Default: the shipped Panda prior; pass several folders to compare them side by side.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from h2a_drake.paths import REPO_ROOT

OBJECTS = ("bowl", "bowl_wide", "cup", "cup_tall", "cup_handle", "mug", "cookie_box")


def grasp_quality(prior_dir: str, objects=OBJECTS, samples: int = 128, seed: int = 0) -> dict:
    """object -> (share of samples with hold quality > 0.8, median quality)."""
    from h2a_drake.assets.objects import sample_points
    from h2a_drake.priors.checkpoint import load_prior
    from h2a_drake.steering.compose import GraspTermParams, _grasp_hand, grasp_contact_quality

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
        out[obj] = (float(np.mean(q > 0.8)), float(np.median(q)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("priors", nargs="*", default=[str(REPO_ROOT / "models" / "priors" / "panda_agent_object")])
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    print("| prior | " + " | ".join(OBJECTS) + " |")
    print("|---" * (len(OBJECTS) + 1) + "|")
    from h2a_drake.errors import H2AError

    for path in args.priors:
        try:
            r = grasp_quality(path, samples=args.samples, seed=args.seed)
        except H2AError as e:
            print(f"bench_grasp_prior: {e}", file=sys.stderr)
            return 2
        print(f"| {path} | " + " | ".join(f"{r[o][0]:.2f} ({r[o][1]:.2f})" for o in OBJECTS) + " |")
    print("cells: share of sampled grasps whose hold quality > 0.8 (median quality)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
