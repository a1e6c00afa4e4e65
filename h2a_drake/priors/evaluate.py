"""Prior quality on held-out demonstrations (``h2a eval-prior``).

For each held-out demonstration (the dataset's ``heldout`` split, in its recorded frames: no augmentation)
the prior draws K = 16 samples given the demonstration's clouds, and per demonstration we report:

- min-of-K final-pose error: the sample whose final pose is closest (translation error in metres plus
  rotation error scaled by 1 cm per 5 degrees) gives the final translation error (m) and rotation error (deg);
  ``min_final_trans_m`` / ``min_final_rot_deg`` are also reported independently;
- min-of-K ADE: the smallest mean-over-16-steps translation error;
- for agent_object, the final width error of the chosen sample.

Summaries are medians and means over demonstrations, plus the fraction with final error <= 1 cm and
<= 5 degrees. A PNG shows sampled and demonstrated translation traces for a few demonstrations.

The same figures for the *data itself* put them in scale (:func:`data_reference`): K training
demonstrations drawn at random stand in for the K samples (a prior that had learned the training data's
distribution exactly, whatever the clouds), and the nearest of all training demonstrations. A demonstrator
who varies where and how far it pours leaves a min-of-K error that no prior conditioned on the two clouds
alone can go below: PourInBowl's synthetic demos spread their final tilt over 92-123 deg and the pour point
over 10-16 cm from the bowl's axis, so 16 training pours miss a held-out one by 4.0 cm / 19 deg (median).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from h2a_drake.errors import H2AError
from h2a_drake.priors.dataset import PriorDataset, load_dataset
from h2a_drake.priors.model import PriorSamples, TrajectoryPrior
from h2a_drake.priors.rotations import rotation_angle_deg

TRANS_TOL, ROT_TOL = 0.01, 5.0


@dataclass
class EvalResult:
    per_demo: list[dict]
    summary: dict
    samples: list[PriorSamples]
    truth: np.ndarray            # (S, 16, 4, 4)
    truth_width: np.ndarray | None


def score_samples(samples: PriorSamples, X: np.ndarray, width: np.ndarray | None = None) -> dict:
    """Min-of-K errors of K sampled trajectories against one demonstration X (16, 4, 4)."""
    P = samples.poses
    dt = np.linalg.norm(P[:, -1, :3, 3] - X[-1, :3, 3], axis=-1)
    dr = rotation_angle_deg(P[:, -1, :3, :3], X[-1, :3, :3])
    ade = np.linalg.norm(P[:, :, :3, 3] - X[None, :, :3, 3], axis=-1).mean(-1)
    k = int(np.argmin(dt / TRANS_TOL + dr / ROT_TOL))
    out = {"final_trans_m": float(dt[k]), "final_rot_deg": float(dr[k]),
           "min_final_trans_m": float(dt.min()), "min_final_rot_deg": float(dr.min()), "min_ade_m": float(ade.min()),
           "within_tol": bool(dt[k] <= TRANS_TOL and dr[k] <= ROT_TOL)}
    if width is not None and samples.width is not None:
        out["final_width_err_m"] = float(abs(samples.width[k, -1] - width[-1]))
    return out


def evaluate_prior(prior: TrajectoryPrior, ds: PriorDataset, *, num_samples: int = 16, seed: int = 0,
                   split: str = "heldout", max_demos: int | None = None) -> EvalResult:
    if ds.kind != prior.cfg.kind:
        raise H2AError(f"{ds.root}: a {ds.kind} dataset, but the prior is {prior.cfg.kind}")
    idx = ds.subset(split)
    if len(idx) == 0:
        raise H2AError(f"{ds.root}: no '{split}' demonstrations to evaluate on")
    if max_demos is not None:
        idx = idx[:max_demos]
    reference = data_reference(ds, idx, num_samples, seed=seed)
    per, samples = [], []
    for j, i in enumerate(idx):
        g = torch.Generator().manual_seed(seed * 100_003 + j)
        cond = {"P_A": ds.P_A[i]} if ds.P_B is None else {"P_A": ds.P_A[i], "P_B": ds.P_B[i]}
        s = prior.sample(cond, num_samples, g)
        samples.append(s)
        r = score_samples(s, ds.X[i], None if ds.width is None else ds.width[i])
        r["file"] = ds.files[i]
        per.append(r)
    keys = [k for k in per[0] if k not in ("file", "within_tol")]
    summary = {"num_demos": len(per), "num_samples": num_samples, "kind": ds.kind, "data_hash": ds.hash,
               "within_tol_frac": float(np.mean([p["within_tol"] for p in per])), "tolerance": [TRANS_TOL, ROT_TOL]}
    for k in keys:
        v = np.array([p[k] for p in per])
        summary[f"median_{k}"], summary[f"mean_{k}"] = float(np.median(v)), float(v.mean())
    summary.update(reference)
    return EvalResult(per, summary, samples, ds.X[idx], None if ds.width is None else ds.width[idx])


def data_reference(ds: PriorDataset, idx: np.ndarray, num_samples: int = 16, draws: int = 32,
                   seed: int = 0) -> dict:
    """The min-of-K final-pose figures of the data against itself, for the demonstrations ``idx``: K random
    demonstrations of the *training* split in place of the prior's samples (median over ``draws`` draws per
    demonstration, then over demonstrations: ``reference_*``), and the single nearest training demonstration
    (``nearest_train_*``), scored by :func:`score_samples`' rule. Empty (``{}``) when the training split has
    fewer than K demonstrations."""
    pool = np.setdiff1d(ds.subset("train"), idx)
    if len(pool) < num_samples:
        return {}
    rng = np.random.default_rng(seed)
    ref, near = [], []
    for i in idx:
        picks = np.stack([rng.choice(pool, num_samples, replace=False) for _ in range(draws)])
        r = [score_samples(PriorSamples(ds.X[p]), ds.X[i]) for p in picks]
        ref.append([np.median([x["final_trans_m"] for x in r]), np.median([x["final_rot_deg"] for x in r]),
                    np.mean([x["within_tol"] for x in r])])
        n = score_samples(PriorSamples(ds.X[pool]), ds.X[i])
        near.append([n["final_trans_m"], n["final_rot_deg"], n["within_tol"]])
    ref, near = np.array(ref, float), np.array(near, float)
    return {"reference_num_train": int(len(pool)),
            "reference_median_final_trans_m": float(np.median(ref[:, 0])),
            "reference_median_final_rot_deg": float(np.median(ref[:, 1])),
            "reference_within_tol_frac": float(ref[:, 2].mean()),
            "nearest_train_median_final_trans_m": float(np.median(near[:, 0])),
            "nearest_train_median_final_rot_deg": float(np.median(near[:, 1])),
            "nearest_train_within_tol_frac": float(near[:, 2].mean())}


def plot_eval(path: str | Path, res: EvalResult, title: str = "", n_demos: int = 4) -> None:
    """PNG: for up to ``n_demos`` demonstrations, top (x-y) and side (x-z) views of the sampled translation
    traces (thin) against the demonstration (thick black), final points marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from h2a_drake.io import atomic_path

    n = min(n_demos, len(res.samples))
    fig, axes = plt.subplots(2, n, figsize=(3.2 * n, 6.2), squeeze=False)
    for j in range(n):
        S, X = res.samples[j].poses, res.truth[j]
        for row, (a, b, lab) in enumerate([(0, 1, "y"), (0, 2, "z")]):
            ax = axes[row, j]
            for k in range(S.shape[0]):
                ax.plot(S[k, :, a, 3], S[k, :, b, 3], color="tab:blue", alpha=0.35, lw=0.8)
                ax.plot(S[k, -1, a, 3], S[k, -1, b, 3], ".", color="tab:blue", ms=3)
            ax.plot(X[:, a, 3], X[:, b, 3], color="k", lw=2.0)
            ax.plot(X[-1, a, 3], X[-1, b, 3], "o", color="tab:red", ms=5)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel("x [m]"), ax.set_ylabel(f"{lab} [m]")
            if row == 0:
                p = res.per_demo[j]
                ax.set_title(f"{p['file']}\nfinal {p['final_trans_m'] * 100:.1f} cm / {p['final_rot_deg']:.1f} deg",
                             fontsize=8)
    s = res.summary
    fig.suptitle(f"{title}  samples (blue, K={s['num_samples']}) vs held-out data (black); "
                 f"median min-of-K final {s['median_final_trans_m'] * 100:.2f} cm / {s['median_final_rot_deg']:.2f} deg",
                 fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    plt.close(fig)


def evaluate_checkpoint(checkpoint: str | Path, data: str | Path, **kw) -> tuple[TrajectoryPrior, EvalResult]:
    from h2a_drake.priors.checkpoint import load_prior

    prior = load_prior(checkpoint)
    ds = load_dataset(data, num_points=prior.cfg.num_points, kind=prior.cfg.kind)
    return prior, evaluate_prior(prior, ds, **kw)
