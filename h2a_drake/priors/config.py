"""YAML <-> dataclass plumbing for prior training runs (``h2a train CONFIG``).

A run config::

    data: path/to/dataset            # relative paths resolve against the current directory
    out: path/to/run                 # checkpoints go here
    prior:   {kind, horizon, num_points, point_scale, hand, encoder: {...}, unet: {...}, diffusion: {...}}
    augment: {rotation, yaw_range_deg, translation_std, independent}
    train:   {batch_size, steps, lr, ...}

Unknown keys, wrong types and impossible values are one-line :class:`H2AError`.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import asdict, dataclass, field
from pathlib import Path

import yaml

from h2a_drake.errors import H2AError


def build_dataclass(cls, data, where: str):
    """Builds dataclass ``cls`` from a dict, recursing into dataclass fields; strict about keys and types."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise H2AError(f"{where}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise H2AError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(names))})")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in data:
            continue
        kwargs[f.name] = _convert(hints[f.name], data[f.name], f"{where}.{f.name}")
    return cls(**kwargs)


def _convert(tp, value, where: str):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if dataclasses.is_dataclass(tp):
        return build_dataclass(tp, value, where)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _convert(inner[0], value, where)
    if origin is tuple or tp is tuple:
        if not isinstance(value, (list, tuple)):
            raise H2AError(f"{where}: expected a list, got {value!r}")
        elem = args[0] if args else object
        return tuple(_convert(elem, v, f"{where}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        if not isinstance(value, bool):
            raise H2AError(f"{where}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise H2AError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise H2AError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise H2AError(f"{where}: expected a string, got {value!r}")
        return value
    return value


@dataclass
class TrainConfig:
    batch_size: int = 256
    steps: int = 4000
    lr: float = 1e-3
    weight_decay: float = 0.0
    lr_warmup_steps: int = 100
    lr_cosine: bool = True              # cosine decay to 10% after warm-up
    grad_clip: float = 1.0
    ema_decay: float = 0.999            # with warm-up min(decay, (1 + step) / (10 + step))
    checkpoint_every: int = 500
    eval_every: int = 250
    heldout_items: int = 512            # held-out loss over this many (sample, t, noise) draws
    seed: int = 0
    device: str = "auto"                # auto | cpu | cuda
    num_threads: int = 0                # torch CPU threads; 0 = leave torch's default
    balance_groups: bool = False        # draw every sample group (object) equally often; needs groups in the data

    def validate(self) -> None:
        for k in ("batch_size", "steps", "checkpoint_every", "eval_every", "heldout_items"):
            if getattr(self, k) < 1:
                raise H2AError(f"train.{k} must be >= 1, got {getattr(self, k)}")
        if not self.lr > 0 or not 0 <= self.ema_decay < 1:
            raise H2AError("train.lr must be > 0 and train.ema_decay in [0, 1)")
        if self.device not in ("auto", "cpu", "cuda"):
            raise H2AError(f"train.device must be auto, cpu or cuda, got {self.device!r}")


def _prior_cfg():
    from h2a_drake.priors.model import PriorConfig

    return PriorConfig()


def _augment_cfg():
    from h2a_drake.priors.dataset import AugmentConfig

    return AugmentConfig()


@dataclass
class RunConfig:
    data: str = ""
    out: str = ""
    prior: "PriorConfig" = field(default_factory=_prior_cfg)  # noqa: F821
    augment: "AugmentConfig" = field(default_factory=_augment_cfg)  # noqa: F821
    train: TrainConfig = field(default_factory=TrainConfig)

    def validate(self) -> None:
        if not self.data or not self.out:
            raise H2AError("config needs 'data' (dataset folder) and 'out' (run folder)")
        self.prior.validate(), self.augment.validate(), self.train.validate()

    def to_dict(self) -> dict:
        return {"data": self.data, "out": self.out, "prior": self.prior.to_dict(),
                "augment": self.augment.to_dict(), "train": asdict(self.train)}


def _resolve_hints():
    from h2a_drake.priors.dataset import AugmentConfig
    from h2a_drake.priors.model import PriorConfig

    RunConfig.__annotations__["prior"] = PriorConfig
    RunConfig.__annotations__["augment"] = AugmentConfig


def run_config_from_dict(d: dict, base_dir: Path | None = None, where: str = "config") -> RunConfig:
    _resolve_hints()
    cfg = build_dataclass(RunConfig, d, where)
    if base_dir is not None:
        for k in ("data", "out"):
            v = getattr(cfg, k)
            if v and not Path(v).is_absolute():
                setattr(cfg, k, str((base_dir / v).resolve()))
    cfg.validate()
    return cfg


def load_run_config(path: str | Path, overrides: dict | None = None) -> RunConfig:
    """Reads a YAML run config; relative ``data``/``out`` resolve against the current directory."""
    path = Path(path)
    if not path.is_file():
        raise H2AError(f"{path}: config file not found")
    try:
        d = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise H2AError(f"{path}: invalid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(d, dict):
        raise H2AError(f"{path}: expected a mapping at the top level")
    for k, v in (overrides or {}).items():
        node = d
        *head, last = k.split(".")
        for h in head:
            node = node.setdefault(h, {})
        node[last] = v
    return run_config_from_dict(d, Path.cwd(), where=str(path))
