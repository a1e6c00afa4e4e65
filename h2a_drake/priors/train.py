"""Prior training (paper §3): eps-prediction DDPM loss, exact rigid augmentation, EMA, held-out loss,
periodic checkpoints and exact resume. ``h2a train CONFIG`` calls :func:`train`.

All training randomness (batches, augmentation, timesteps, noise) comes from one CPU ``torch.Generator``
saved in the checkpoint, so a resumed run continues as if it had never stopped (on the CPU, bit for bit).
"""

from __future__ import annotations

import copy
import math
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from h2a_drake.errors import H2AError
from h2a_drake.priors.checkpoint import read_train_state, restore_train_state, save_prior, save_train_state
from h2a_drake.priors.config import RunConfig
from h2a_drake.priors.dataset import PriorDataset, augment, load_dataset
from h2a_drake.priors.model import TrajectoryPrior

#: clouds are stored at this multiple of num_points; each batch draws num_points of them at random.
STORE_FACTOR = 2
STD_FLOOR = 1e-3


@dataclass
class TrainResult:
    out_dir: Path
    step: int
    heldout_loss: float | None
    history: list[dict]


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise H2AError("train.device is cuda but no CUDA device is available")
    return torch.device(name)


class Batcher:
    """Draws augmented, normalised training batches from an in-memory dataset."""

    def __init__(self, ds: PriorDataset, idx: np.ndarray, prior: TrajectoryPrior, cfg: RunConfig):
        self.kind, self.prior, self.aug = ds.kind, prior, cfg.augment
        self.n_points = cfg.prior.num_points
        self.P_A = torch.from_numpy(ds.P_A[idx])
        self.P_B = torch.from_numpy(ds.P_B[idx]) if ds.P_B is not None else None
        self.X = torch.from_numpy(ds.X[idx])
        self.W = torch.from_numpy(ds.width[idx]) if ds.width is not None else None

    def __len__(self) -> int:
        return self.X.shape[0]

    def draw(self, rows: torch.Tensor, g: torch.Generator, device: torch.device):
        """(P_A, P_B, x0) for dataset rows, augmented; clouds (B, num_points, 3) in metres on ``device``."""
        pick = torch.randperm(self.P_A.shape[1], generator=g)[: self.n_points]
        P_A = self.P_A[rows][:, pick]
        P_B = self.P_B[rows][:, pick] if self.P_B is not None else None
        P_A, P_B, X = augment(self.kind, P_A, P_B, self.X[rows], self.aug, g)
        x0 = self.prior.trajectories_to_x(X.to(device), None if self.W is None else self.W[rows].to(device))
        return P_A.to(device), (P_B.to(device) if P_B is not None else None), x0


def compute_normalizer(batcher: Batcher, g: torch.Generator, n: int = 8192) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-dimension mean/std of the *augmented* training trajectories (so x0 is ~unit scale)."""
    prior = batcher.prior
    rows = torch.randint(len(batcher), (n,), generator=g)
    _, _, X = augment(batcher.kind, batcher.P_A[rows][:, :1], None if batcher.P_B is None else batcher.P_B[rows][:, :1],
                      batcher.X[rows], batcher.aug, g)
    from h2a_drake.priors.rotations import poses_to_vec

    v = poses_to_vec(X)
    if batcher.W is not None:
        v = torch.cat([v, batcher.W[rows][..., None]], -1)
    v = v.reshape(-1, v.shape[-1])
    return v.mean(0).float(), v.std(0).clamp_min(STD_FLOOR).float()


class EMA:
    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = decay
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module, step: int) -> None:
        d = min(self.decay, (1 + step) / (10 + step))
        for pe, pm in zip(self.model.parameters(), model.parameters()):
            pe.mul_(d).add_(pm.detach(), alpha=1 - d)
        for be, bm in zip(self.model.buffers(), model.buffers()):
            be.copy_(bm)


@torch.no_grad()
def heldout_loss(model: TrajectoryPrior, batcher: Batcher | None, n_items: int, seed: int, device) -> float | None:
    """Mean eps-MSE over a fixed set of (held-out sample, augmentation, t, noise) draws."""
    if batcher is None or len(batcher) == 0:
        return None
    g = torch.Generator().manual_seed(10_000 + seed)
    model.eval()
    total, count = 0.0, 0
    for start in range(0, n_items, 256):
        b = min(256, n_items - start)
        rows = torch.arange(start, start + b) % len(batcher)
        P_A, P_B, x0 = batcher.draw(rows, g, device)
        t = torch.randint(model.cfg.diffusion.num_train_steps, (b,), generator=g).to(device)
        eps = torch.randn(x0.shape, generator=g).to(device)
        total += float(model.loss(x0, model.encode_tensors(P_A, P_B), t, eps)) * b
        count += b
    return total / count


def _lr_at(cfg, step: int) -> float:
    tc = cfg.train
    if step < tc.lr_warmup_steps:
        return tc.lr * (step + 1) / tc.lr_warmup_steps
    if not tc.lr_cosine:
        return tc.lr
    p = (step - tc.lr_warmup_steps) / max(1, tc.steps - tc.lr_warmup_steps)
    return tc.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(p, 1.0))))


def _config_diff(a: dict, b: dict, prefix: str = "") -> str | None:
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            d = _config_diff(va, vb, f"{prefix}{k}.")
            if d:
                return d
        elif va != vb:
            return f"{prefix}{k}: {vb!r} in the checkpoint vs {va!r} now"
    return None


def balanced_row_weights(groups: np.ndarray) -> tuple[torch.Tensor, np.ndarray]:
    """Per-row draw weights (S,) under which every group is drawn equally often, and the groups' sizes."""
    _, inverse, counts = np.unique(np.asarray(groups), return_inverse=True, return_counts=True)
    return torch.from_numpy(1.0 / counts[inverse.ravel()]).double(), counts


#: training settings that may change on resume (extend a run, change logging)
RESUMABLE = ("steps", "checkpoint_every", "eval_every", "device", "num_threads")


def train(cfg: RunConfig, *, resume: bool = False, progress: bool = True, command: str | None = None,
          log=print) -> TrainResult:
    """Trains a prior per ``cfg``; writes ``out/latest.*`` (training state) and ``out/prior.*`` (EMA prior)
    every ``checkpoint_every`` steps and at the end."""
    cfg.validate()
    tc = cfg.train
    if tc.num_threads > 0:
        torch.set_num_threads(tc.num_threads)
    device = resolve_device(tc.device)
    out = Path(cfg.out)
    command = command or " ".join(shlex.quote(a) for a in ["h2a", *sys.argv[1:]])

    ds = load_dataset(cfg.data, num_points=cfg.prior.num_points * STORE_FACTOR, kind=cfg.prior.kind, seed=tc.seed)
    if cfg.prior.kind == "agent_object" and cfg.prior.hand is None:
        cfg.prior.hand = ds.hand
    if cfg.prior.kind == "agent_object" and ds.hand is not None and cfg.prior.hand != ds.hand:
        raise H2AError(f"{cfg.data}: dataset is for hand {ds.hand!r}, config says prior.hand {cfg.prior.hand!r}")

    torch.manual_seed(tc.seed)                      # initial weights
    model = TrajectoryPrior(cfg.prior).to(device)
    g = torch.Generator().manual_seed(tc.seed)
    train_b = Batcher(ds, ds.subset("train"), model, cfg)
    held = ds.subset("heldout")
    held_b = Batcher(ds, held, model, cfg) if len(held) else None

    row_weights = None
    if tc.balance_groups:
        if ds.group is None:
            raise H2AError(f"{cfg.data}: train.balance_groups needs sample groups, and the manifest records none "
                           "(rebuild the dataset, e.g. with h2a grasp-dataset)")
        row_weights, counts = balanced_row_weights(ds.group[ds.subset("train")])
        log(f"balanced sampling over {len(counts)} groups of {counts.min()}–{counts.max()} training samples")
    optimizer = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
    step, history = 0, []
    state_exists = (out / "latest.json").is_file()
    if resume and state_exists:
        meta, tensors = read_train_state(out)
        now = cfg.to_dict()
        then = meta.get("run_config", {})
        for d in (now, then):
            d.pop("out", None), d.pop("data", None)
            for k in RESUMABLE:
                d.get("train", {}).pop(k, None)
        diff = _config_diff(now, then)
        if diff:
            raise H2AError(f"{out}: checkpoint is from another config ({diff}); use another 'out' or drop --resume")
        if meta.get("data_hash") != ds.hash:
            raise H2AError(f"{out}: checkpoint was trained on other data (data hash {str(meta.get('data_hash'))[:12]} "
                           f"vs {ds.hash[:12]} now)")
        ema = EMA(model, tc.ema_decay)
        restore_train_state(meta, tensors, model=model, ema=ema.model, optimizer=optimizer, generator=g,
                            where=str(out / "latest.safetensors"))
        step, history = int(meta["step"]), list(meta.get("history", []))
        log(f"resumed {out} at step {step}")
    else:
        if state_exists and not resume:
            raise H2AError(f"{out}: holds a training run already; pass --resume to continue it or choose another 'out'")
        mean, std = compute_normalizer(train_b, g)
        model.set_normalizer(mean, std)
        ema = EMA(model, tc.ema_decay)
    out.mkdir(parents=True, exist_ok=True)

    def checkpoint(hl):
        save_train_state(out, model=model, ema=ema.model, optimizer=optimizer, generator=g, step=step,
                         run_config=cfg.to_dict(), data_hash=ds.hash, history=history)
        save_prior(out / "prior", ema.model, data_hash=ds.hash, data_label=ds.label, step=step, heldout_loss=hl,
                   command=command, cloud_frame=ds.cloud_frame)

    from tqdm import tqdm

    bar = tqdm(total=tc.steps, initial=step, disable=not progress, desc=f"train {cfg.prior.kind}", unit="step",
               dynamic_ncols=True)
    T = cfg.prior.diffusion.num_train_steps
    running, hl = None, (history[-1].get("heldout_loss") if history else None)
    while step < tc.steps:
        model.train()
        rows = (torch.multinomial(row_weights, tc.batch_size, replacement=True, generator=g)
                if row_weights is not None else torch.randint(len(train_b), (tc.batch_size,), generator=g))
        P_A, P_B, x0 = train_b.draw(rows, g, device)
        t = torch.randint(T, (tc.batch_size,), generator=g).to(device)
        eps = torch.randn(x0.shape, generator=g).to(device)
        for group in optimizer.param_groups:
            group["lr"] = _lr_at(cfg, step)
        loss = model.loss(x0, model.encode_tensors(P_A, P_B), t, eps)
        if not torch.isfinite(loss):
            raise H2AError(f"training diverged at step {step} (loss {float(loss)}); lower train.lr")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if tc.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
        optimizer.step()
        step += 1
        ema.update(model, step)
        lv = loss.item()
        running = lv if running is None else 0.98 * running + 0.02 * lv
        if step % tc.eval_every == 0 or step == tc.steps:
            hl = heldout_loss(ema.model, held_b, tc.heldout_items, tc.seed, device)
            history.append({"step": step, "train_loss": running, "heldout_loss": hl})
        bar.set_postfix(loss=f"{running:.4f}", heldout="-" if hl is None else f"{hl:.4f}")
        bar.update(1)
        if step % tc.checkpoint_every == 0 or step == tc.steps:
            checkpoint(hl)
    bar.close()
    if not (out / "prior.json").is_file():          # resumed at or past the end
        checkpoint(hl)
    return TrainResult(out_dir=out, step=step, heldout_loss=hl, history=history)
