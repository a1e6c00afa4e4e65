"""Prior checkpoints: ``NAME.safetensors`` (tensors) + ``NAME.json`` (config and provenance).

Two forms, both written atomically:

- the *prior* (``prior.safetensors`` / ``prior.json``): the EMA weights and the normaliser, all that
  sampling needs. JSON: ``{"format": "h2a-prior", "version": 1, "prior": PriorConfig dict, "data_hash",
  "data_label", "step", "heldout_loss", "command", "created"}``;
- the *training state* (``latest.*``): raw and EMA weights, optimiser moments, the training RNG state,
  with the full run config, so that ``h2a train --resume`` continues exactly.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from h2a_drake.errors import H2AError
from h2a_drake.io import atomic_path, write_json_atomic

PRIOR_FORMAT = "h2a-prior"
STATE_FORMAT = "h2a-prior-train-state"


def _pair(path: str | Path) -> tuple[Path, Path]:
    """CHECKPOINT may be given as X.safetensors, X.json, X, or a run folder (-> prior.*)."""
    p = Path(path)
    if p.is_dir():
        p = p / "prior.safetensors"
    if p.suffix in (".safetensors", ".json"):
        p = p.with_suffix("")
    return p.with_suffix(".safetensors"), p.with_suffix(".json")


def _save_tensors(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    with atomic_path(path) as tmp:
        save_file({k: v.detach().cpu().contiguous() for k, v in tensors.items()}, str(tmp))


def _read_json(path: Path, fmt: str) -> dict:
    if not path.is_file():
        raise H2AError(f"{path}: checkpoint config not found")
    try:
        meta = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise H2AError(f"{path}: invalid JSON ({e.msg})") from None
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise H2AError(f"{path}: not an {fmt} checkpoint")
    return meta


def _read_tensors(path: Path) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise H2AError(f"{path}: checkpoint weights not found")
    try:
        return load_file(str(path))
    except (SafetensorError, OSError, ValueError) as e:
        raise H2AError(f"{path}: cannot read safetensors ({str(e).splitlines()[0][:80]})") from None


def load_state_into(module: torch.nn.Module, tensors: dict[str, torch.Tensor], where: str, prefix: str = "") -> None:
    """Strict load; a key or shape mismatch (another config's checkpoint) is one line."""
    sd = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}
    own = module.state_dict()
    missing = sorted(set(own) - set(sd))
    extra = sorted(set(sd) - set(own))
    bad = sorted(k for k in set(own) & set(sd) if own[k].shape != sd[k].shape)
    if missing or extra or bad:
        what = (f"{len(missing)} missing" if missing else "") + (f" {len(extra)} unexpected" if extra else "") + (
            f" {len(bad)} of other shape (e.g. {bad[0]}: {tuple(sd[bad[0]].shape)} vs {tuple(own[bad[0]].shape)})"
            if bad else "")
        raise H2AError(f"{where}: weights do not match the model's config ({what.strip()} tensors); "
                       f"is it a checkpoint of another config?")
    module.load_state_dict(sd, strict=True)


def save_prior(path: str | Path, prior, *, data_hash: str, data_label: str, step: int,
               heldout_loss: float | None, command: str, cloud_frame: str | None = None) -> tuple[Path, Path]:
    w, j = _pair(path)
    _save_tensors(w, prior.state_dict())
    write_json_atomic(j, {"format": PRIOR_FORMAT, "version": 1, "prior": prior.cfg.to_dict(), "data_hash": data_hash,
                          "data_label": data_label, "step": step, "heldout_loss": heldout_loss,
                          "command": command, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                          **({"cloud_frame": cloud_frame} if cloud_frame else {})})
    return w, j


def read_prior_meta(path: str | Path) -> dict:
    return _read_json(_pair(path)[1], PRIOR_FORMAT)


def load_prior(path: str | Path, *, kind: str | None = None, hand: str | None = None, device: str = "cpu"):
    """Loads a prior for sampling (eval mode). ``kind``/``hand``: what the caller needs; a prior of
    another kind, or trained for another hand, is one clear line."""
    from h2a_drake.priors.model import PriorConfig, TrajectoryPrior

    w, j = _pair(path)
    meta = _read_json(j, PRIOR_FORMAT)
    cfg = PriorConfig.from_dict(meta.get("prior"))
    if kind is not None and cfg.kind != kind:
        raise H2AError(f"{j}: a {cfg.kind} prior, expected {kind}")
    if hand is not None and cfg.hand != hand:
        raise H2AError(f"{j}: prior trained for hand {cfg.hand!r}, not {hand!r}")
    if cfg.kind == "object_object":
        from h2a_drake.video.fitting import CLOUD_FRAME

        frame = meta.get("cloud_frame", "centroid")  # priors from before the convention was recorded
        if frame != CLOUD_FRAME:
            raise H2AError(f"{j}: prior trained on '{frame}' object frames, this version uses '{CLOUD_FRAME}' "
                           "(rebuild its dataset and retrain it)")
    prior = TrajectoryPrior(cfg)
    load_state_into(prior, _read_tensors(w), str(w))
    prior.meta = meta
    return prior.to(device).eval()


# ------------------------------------------------------------------------------------------ train state


def save_train_state(out_dir: Path, *, model, ema, optimizer, generator: torch.Generator, step: int,
                     run_config: dict, data_hash: str, history: list[dict]) -> None:
    tensors = {f"model.{k}": v for k, v in model.state_dict().items()}
    tensors.update({f"ema.{k}": v for k, v in ema.state_dict().items()})
    opt = optimizer.state_dict()
    for i, st in opt["state"].items():
        for name, v in st.items():
            tensors[f"optim.{i}.{name}"] = v if isinstance(v, torch.Tensor) else torch.tensor(v)
    tensors["rng.train"] = generator.get_state()
    _save_tensors(out_dir / "latest.safetensors", tensors)
    write_json_atomic(out_dir / "latest.json", {"format": STATE_FORMAT, "version": 1, "step": step,
                                                "run_config": run_config, "data_hash": data_hash,
                                                "param_groups": opt["param_groups"], "history": history})


def read_train_state(out_dir: Path) -> tuple[dict, dict[str, torch.Tensor]]:
    return _read_json(out_dir / "latest.json", STATE_FORMAT), _read_tensors(out_dir / "latest.safetensors")


def restore_train_state(meta: dict, tensors: dict, *, model, ema, optimizer, generator: torch.Generator,
                        where: str) -> None:
    load_state_into(model, tensors, where, "model.")
    load_state_into(ema, tensors, where, "ema.")
    state: dict[int, dict] = {}
    for k, v in tensors.items():
        if k.startswith("optim."):
            _, i, name = k.split(".", 2)
            state.setdefault(int(i), {})[name] = v
    try:
        optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    except (ValueError, KeyError) as e:
        raise H2AError(f"{where}: optimiser state does not match ({e})") from None
    generator.set_state(tensors["rng.train"])
