"""Prior training: it learns, checkpoints load, resume is exact, mismatches are one line; the CLI (SYNTHETIC data)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from h2a_drake.cli import main
from h2a_drake.errors import H2AError
from h2a_drake.priors.checkpoint import load_prior
from h2a_drake.priors.config import run_config_from_dict
from h2a_drake.priors.dataset import make_synthetic_dataset, write_dataset
from h2a_drake.priors.train import train

torch.set_num_threads(1)

TINY_PRIOR = {"num_points": 32, "encoder": {"feature_dim": 16, "hidden": [8, 16]},
              "unet": {"down_dims": [8, 16], "time_embed_dim": 8}}
TINY_TRAIN = {"batch_size": 8, "steps": 6, "eval_every": 3, "checkpoint_every": 3, "heldout_items": 16,
              "lr_warmup_steps": 2, "num_threads": 1, "device": "cpu"}


def cfg_for(data, out, kind="object_object", prior=None, train_over=None, augment=None):
    return run_config_from_dict({"data": str(data), "out": str(out), "prior": {**TINY_PRIOR, "kind": kind, **(prior or {})},
                                 "augment": augment or {}, "train": {**TINY_TRAIN, **(train_over or {})}})


@pytest.fixture(scope="module")
def oo(tmp_path_factory):
    return make_synthetic_dataset(tmp_path_factory.mktemp("oo"), "object_object", 8, 2, n_points=64)


def _ema(out):
    from safetensors.torch import load_file

    return {k: v for k, v in load_file(str(out / "latest.safetensors")).items() if k.startswith(("ema.", "model.", "optim."))}


def test_train_writes_loadable_prior_and_resume_is_exact(oo, tmp_path):
    r = train(cfg_for(oo, tmp_path / "a"), progress=False, command="test")
    assert r.step == 6 and r.heldout_loss is not None and len(r.history) == 2
    meta = json.loads((tmp_path / "a" / "prior.json").read_text())
    assert meta["step"] == 6 and meta["command"] == "test" and len(meta["data_hash"]) == 64
    prior = load_prior(tmp_path / "a" / "prior.safetensors", kind="object_object")
    s = prior.sample({"P_A": np.zeros((5, 3)) + [[0.01, 0, 0]], "P_B": np.ones((9, 3)) * 0.02}, 3,
                     torch.Generator().manual_seed(0))
    assert s.poses.shape == (3, 16, 4, 4)
    # 3 steps, stop, resume to 6 == 6 straight
    train(cfg_for(oo, tmp_path / "b", train_over={"steps": 3}), progress=False)
    r2 = train(cfg_for(oo, tmp_path / "b"), resume=True, progress=False, log=lambda *_: None)
    assert r2.step == 6
    a, b = _ema(tmp_path / "a"), _ema(tmp_path / "b")
    assert a.keys() == b.keys()
    for k in a:
        torch.testing.assert_close(a[k], b[k], atol=0, rtol=0, msg=k)


def test_resume_and_load_mismatches_are_one_line(oo, tmp_path):
    train(cfg_for(oo, tmp_path / "r"), progress=False)
    with pytest.raises(H2AError, match="holds a training run already"):
        train(cfg_for(oo, tmp_path / "r"), progress=False)
    with pytest.raises(H2AError, match=r"another config \(prior.unet.down_dims"):
        train(cfg_for(oo, tmp_path / "r", prior={"unet": {"down_dims": [8, 24], "time_embed_dim": 8}}), resume=True,
              progress=False)
    other = make_synthetic_dataset(tmp_path / "other", "object_object", 8, 2, seed=5, n_points=64)
    with pytest.raises(H2AError, match="trained on other data"):
        train(cfg_for(other, tmp_path / "r"), resume=True, progress=False)
    with pytest.raises(H2AError, match="a object_object prior, expected agent_object"):
        load_prior(tmp_path / "r", kind="agent_object")
    # weights of one config under the JSON of another
    meta = json.loads((tmp_path / "r" / "prior.json").read_text())
    meta["prior"]["unet"]["down_dims"] = [8, 32]
    (tmp_path / "r" / "prior.json").write_text(json.dumps(meta))
    with pytest.raises(H2AError, match="do not match the model's config") as e:
        load_prior(tmp_path / "r")
    assert "\n" not in str(e.value)


def test_agent_object_prior_records_its_hand(tmp_path):
    data = make_synthetic_dataset(tmp_path / "ao", "agent_object", 6, 2, n_points=48, hand="gripper_x")
    train(cfg_for(data, tmp_path / "run", kind="agent_object"), progress=False)
    p = load_prior(tmp_path / "run", hand="gripper_x")
    assert p.cfg.hand == "gripper_x"
    with pytest.raises(H2AError, match="trained for hand 'gripper_x', not 'panda_hand'"):
        load_prior(tmp_path / "run", hand="panda_hand")
    with pytest.raises(H2AError, match="dataset is for hand"):
        train(cfg_for(data, tmp_path / "run2", kind="agent_object", prior={"hand": "panda_hand"}), progress=False)


def test_training_lowers_the_heldout_loss(oo, tmp_path):
    # An untrained eps-predictor scores ~1 (the noise variance); a short run must clearly improve on held-out
    # SYNTHETIC demos and keep improving. (Sample quality is shown by `h2a eval-prior` on a full CPU run.)
    cfg = cfg_for(oo, tmp_path / "run", prior={"unet": {"down_dims": [16, 32], "time_embed_dim": 32}},
                  train_over={"steps": 120, "batch_size": 16, "lr": 3e-3, "eval_every": 40,
                                                   "checkpoint_every": 120, "heldout_items": 64,
                                                   "ema_decay": 0.9})
    r = train(cfg, progress=False)
    held = [h["heldout_loss"] for h in r.history]
    assert len(held) == 3 and held[2] < held[1] < held[0] and held[-1] < min(0.85, held[0] - 0.1), held


def test_cli_train_eval_and_bad_data(tmp_path, capsys):
    data = tmp_path / "data"
    assert main(["synth-prior-data", str(data), "--kind", "object_object", "--train", "6", "--heldout", "2",
                 "--points", "64"]) == 0
    cfgf = tmp_path / "c.yaml"
    import yaml

    cfgf.write_text(yaml.safe_dump({"data": str(data), "out": str(tmp_path / "run"),
                                    "prior": {**TINY_PRIOR, "kind": "object_object"}, "train": TINY_TRAIN}))
    assert main(["train", str(cfgf), "--no-progress", "--steps", "4", "--set", "augment.target_rotation=none"]) == 0
    meta = json.loads((tmp_path / "run" / "prior.json").read_text())
    assert meta["step"] == 4 and "--steps 4" in meta["command"] and meta["data_label"] == "synthetic"
    assert main(["eval-prior", str(tmp_path / "run"), "--data", str(data), "--samples", "4", "--json",
                 str(tmp_path / "e.json"), "--png", str(tmp_path / "e.png")]) == 0
    out = capsys.readouterr().out
    assert "min-of-4 final pose error" in out and "4 random training demos as the samples" in out
    rep = json.loads((tmp_path / "e.json").read_text())
    assert rep["summary"]["num_demos"] == 2 and len(rep["per_demo"]) == 2
    assert rep["summary"]["median_final_trans_m"] >= 0 and (tmp_path / "e.png").stat().st_size > 1000
    # NaN in the data: one line, exit 2
    s = dict(np.load(data / "s00000.npz"))
    s["X_BA"][3, 0, 3] = np.nan
    np.savez(data / "s00000.npz", **s)
    assert main(["train", str(cfgf), "--no-progress", "--out", str(tmp_path / "run2")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "X_BA contains NaN" in err and err.count("\n") == 1
    assert main(["train", str(cfgf), "--set", "prior.unet.kernel_size=4"]) == 2
    assert "kernel_size must be odd" in capsys.readouterr().err


def test_an_object_object_prior_records_its_frame_convention_and_another_is_refused(oo, tmp_path):
    from h2a_drake.video.fitting import CLOUD_FRAME

    train(cfg_for(oo, tmp_path / "run"), progress=False)
    meta_file = tmp_path / "run" / "prior.json"
    meta = json.loads(meta_file.read_text())
    assert meta["cloud_frame"] == CLOUD_FRAME
    load_prior(tmp_path / "run", kind="object_object")
    for frame in ("centroid", None):  # another convention, or none recorded (priors from before it was)
        if frame is None:
            meta.pop("cloud_frame")
        else:
            meta["cloud_frame"] = frame
        meta_file.write_text(json.dumps(meta))
        with pytest.raises(H2AError, match="prior trained on 'centroid' object frames, this version uses 'support'"):
            load_prior(tmp_path / "run", kind="object_object")


def test_balanced_groups_draw_a_rare_object_as_often_as_a_common_one(tmp_path):
    from h2a_drake.priors.dataset import load_dataset
    from h2a_drake.priors.train import balanced_row_weights

    # The Panda's grasp data: 18 bowl grasps beside 40 of each cup. Drawn uniformly the bowl gets 18/58.
    groups = np.array(["bowl"] * 18 + ["cup"] * 40)
    w, counts = balanced_row_weights(groups)
    assert sorted(counts.tolist()) == [18, 40]
    rows = torch.multinomial(w, 20000, replacement=True, generator=torch.Generator().manual_seed(0))
    share = float(np.mean(groups[rows.numpy()] == "bowl"))
    assert 0.48 < share < 0.52
    # Groups travel in the manifest; training asks for them only when told to balance.
    data = make_synthetic_dataset(tmp_path / "ao", "agent_object", 6, 2, n_points=48, hand="gripper_x")
    with pytest.raises(H2AError, match="balance_groups needs sample groups"):
        train(cfg_for(data, tmp_path / "run", kind="agent_object", train_over={"balance_groups": True}), progress=False)
    ds = load_dataset(data, num_points=32)
    samples = [{"P_A": ds.P_A[i], "X_AE": ds.X[i], "width": ds.width[i]} for i in range(len(ds.X))]
    grouped = write_dataset(tmp_path / "grouped", "agent_object", samples, list(ds.split), label="t", hand="gripper_x",
                            groups=["a" if i % 3 else "b" for i in range(len(samples))])
    assert load_dataset(grouped, num_points=32).group.tolist() == ["b" if i % 3 == 0 else "a" for i in range(len(samples))]
    train(cfg_for(grouped, tmp_path / "run2", kind="agent_object", train_over={"balance_groups": True}), progress=False)
    assert (tmp_path / "run2" / "prior.json").is_file()


def test_eval_prior_reports_the_data_against_itself(oo):
    """The reference: K training demos in place of the samples. Identical demos miss by nothing; training
    demos whose final pose lies 5 cm from every held-out one miss by 5 cm, and none is within tolerance."""
    import dataclasses

    from h2a_drake.priors.dataset import load_dataset
    from h2a_drake.priors.evaluate import data_reference

    ds = load_dataset(oo, num_points=32)
    tr, ho = ds.subset("train"), ds.subset("heldout")
    X = np.repeat(ds.X[ho[:1]], len(ds.X), axis=0)
    same = data_reference(dataclasses.replace(ds, X=X), ho, num_samples=4, draws=3)
    assert same["reference_median_final_trans_m"] == pytest.approx(0.0, abs=1e-12)
    assert same["reference_within_tol_frac"] == 1.0 and same["reference_num_train"] == len(tr)
    X = X.copy()
    X[tr, :, 0, 3] += 0.05
    far = data_reference(dataclasses.replace(ds, X=X), ho, num_samples=4, draws=3)
    assert far["reference_median_final_trans_m"] == pytest.approx(0.05)
    assert far["nearest_train_median_final_trans_m"] == pytest.approx(0.05)
    assert far["reference_within_tol_frac"] == 0.0 and far["nearest_train_within_tol_frac"] == 0.0
    # fewer training demos than K samples: no reference
    assert data_reference(ds, ho, num_samples=len(tr) + 1) == {}
