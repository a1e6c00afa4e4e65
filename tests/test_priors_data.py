"""Prior datasets: format, loader checks (NaN, shapes), the data hash, exact rigid augmentation; on SYNTHETIC data."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from h2a_drake.errors import H2AError
from h2a_drake.priors.dataset import (
    AugmentConfig,
    augment,
    dataset_hash,
    load_dataset,
    make_synthetic_dataset,
    synthetic_agent_object,
    synthetic_object_object,
    write_dataset,
)

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def oo_dir(tmp_path_factory):
    return make_synthetic_dataset(tmp_path_factory.mktemp("oo"), "object_object", 6, 2, seed=0, n_points=64)


def test_synthetic_dataset_loads_with_splits_and_resampling(oo_dir, tmp_path):
    ds = load_dataset(oo_dir, num_points=32)
    assert ds.kind == "object_object" and ds.label == "synthetic"
    assert ds.P_A.shape == (8, 32, 3) and ds.P_B.shape == (8, 32, 3) and ds.X.shape == (8, 16, 4, 4)
    assert list(ds.subset("heldout")) == [6, 7] and ds.width is None
    ao = load_dataset(make_synthetic_dataset(tmp_path / "ao", "agent_object", 3, 1, n_points=40), num_points=64)
    assert ao.P_A.shape == (4, 64, 3) and ao.width.shape == (4, 16) and ao.P_B is None
    assert ao.hand == "synthetic_parallel_gripper"
    np.testing.assert_allclose(ao.width[:, 0], 0.08)          # open at the start, closed to the cup at the end
    assert np.all(ao.width[:, -1] < 0.08)


def test_hash_covers_the_sample_files(oo_dir, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(oo_dir, copy)
    assert dataset_hash(copy) == dataset_hash(oo_dir)
    s = dict(np.load(copy / "s00000.npz"))
    s["P_A"] = s["P_A"] + 1e-3
    np.savez(copy / "s00000.npz", **s)
    assert dataset_hash(copy) != dataset_hash(oo_dir)


def _one_bad(tmp_path, **change):
    s = synthetic_object_object(np.random.default_rng(0), 32)
    s.update(change)
    write_dataset(tmp_path, "object_object", [s], ["train"], label="test")
    return tmp_path


@pytest.mark.parametrize("change, message", [
    ({"P_A": np.full((32, 3), np.nan)}, "P_A contains NaN"),
    ({"P_B": np.zeros((32, 2))}, "P_B must have shape (N, 3)"),
    ({"X_BA": np.zeros((16, 3, 4))}, "X_BA must have shape (H, 4, 4)"),
    ({"X_BA": np.tile(np.diag([2.0, 1, 1, 1]), (16, 1, 1))}, "not a sequence of rigid transforms"),
])
def test_bad_samples_are_one_line_errors(tmp_path, change, message):
    root = _one_bad(tmp_path, **change)
    with pytest.raises(H2AError, match=message.replace("(", r"\(").replace(")", r"\)")) as e:
        load_dataset(root)
    assert "\n" not in str(e.value) and "s00000.npz" in str(e.value)


def test_bad_manifests_are_one_line_errors(tmp_path):
    with pytest.raises(H2AError, match="no manifest.json"):
        load_dataset(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "h2a-prior-dataset", "kind": "other", "samples": []}))
    with pytest.raises(H2AError, match="kind must be one of"):
        load_dataset(tmp_path)
    root = _one_bad(tmp_path / "ok")
    with pytest.raises(H2AError, match="expected agent_object"):
        load_dataset(root, kind="agent_object")


def _pairwise(P, Q):
    return torch.cdist(P.double(), Q.double())


@pytest.mark.parametrize("rotation, target", [("yaw", "yaw"), ("so3", "so3"), ("yaw", "shared"), ("so3", "none")])
def test_object_object_augmentation_is_exact(rotation, target):
    rng = np.random.default_rng(3)
    s = [synthetic_object_object(rng, 40) for _ in range(4)]
    P_A = torch.tensor(np.stack([x["P_A"] for x in s]))
    P_B = torch.tensor(np.stack([x["P_B"] for x in s]))
    X = torch.tensor(np.stack([x["X_BA"][:16] for x in s]))
    cfg = AugmentConfig(rotation=rotation, target_rotation=target, translation_std=0.05)
    A2, B2, X2 = augment("object_object", P_A, P_B, X, cfg, torch.Generator().manual_seed(0))
    assert not torch.allclose(A2, P_A)
    for h in (0, 7, 15):
        # the tool cloud placed along the trajectory, seen from the target cloud, is physically unchanged
        before = _pairwise(P_A.double() @ X[:, h, :3, :3].transpose(1, 2) + X[:, None, h, :3, 3], P_B)
        after = _pairwise(A2.double() @ X2[:, h, :3, :3].transpose(1, 2) + X2[:, None, h, :3, 3], B2)
        torch.testing.assert_close(after, before, atol=1e-5, rtol=0)
    if target == "none":
        torch.testing.assert_close(B2, P_B)
    # yaw keeps gravity: the vertical axis of B is unchanged
    if target in ("yaw", "shared") and rotation == "yaw":
        torch.testing.assert_close((B2[:, :, 2] - B2[:, :, 2].mean(1, keepdim=True)).double(),
                                   (P_B[:, :, 2] - P_B[:, :, 2].mean(1, keepdim=True)).double(), atol=1e-5, rtol=0)


def test_agent_object_augmentation_is_exact():
    rng = np.random.default_rng(4)
    s = [synthetic_agent_object(rng, 40) for _ in range(3)]
    P_A = torch.tensor(np.stack([x["P_A"] for x in s]))
    X = torch.tensor(np.stack([x["X_AE"] for x in s]))
    A2, none, X2 = augment("agent_object", P_A, None, X, AugmentConfig(rotation="so3", translation_std=0.1),
                           torch.Generator().manual_seed(1))
    assert none is None
    # the object's points seen from the hand frame E are unchanged: X_EA P_A
    def in_E(Xae, P):
        R, t = Xae[..., :3, :3], Xae[..., :3, 3]
        return (P.double()[:, None] - t[:, :, None]) @ R
    torch.testing.assert_close(in_E(X2, A2), in_E(X, P_A), atol=1e-5, rtol=0)


def test_origin_jitter_moves_each_frame_on_its_own_and_keeps_the_physics():
    rng = np.random.default_rng(5)
    s = [synthetic_object_object(rng, 40) for _ in range(64)]
    P_A = torch.tensor(np.stack([x["P_A"] for x in s]))
    P_B = torch.tensor(np.stack([x["P_B"] for x in s]))
    X = torch.tensor(np.stack([x["X_BA"][:16] for x in s]))
    cfg = AugmentConfig(rotation="yaw", target_rotation="shared", origin_jitter_m=0.02)
    A2, B2, X2 = augment("object_object", P_A, P_B, X, cfg, torch.Generator().manual_seed(0))
    for h in (0, 15):
        before = _pairwise(P_A.double() @ X[:, h, :3, :3].transpose(1, 2) + X[:, None, h, :3, 3], P_B)
        after = _pairwise(A2.double() @ X2[:, h, :3, :3].transpose(1, 2) + X2[:, None, h, :3, 3], B2)
        torch.testing.assert_close(after, before, atol=1e-5, rtol=0)
    # the clouds' centres move horizontally by ~2 cm per axis, A and B independently; heights keep
    cA, cB = A2.double().mean(1), B2.double().mean(1)
    zA0, zB0 = P_A.double().mean(1)[:, 2], P_B.double().mean(1)[:, 2]
    torch.testing.assert_close(cA[:, 2], zA0, atol=1e-6, rtol=0)
    torch.testing.assert_close(cB[:, 2], zB0, atol=1e-6, rtol=0)
    # with a shared yaw and no jitter A's and B's centres turn together; the jitter decorrelates them
    sep = torch.linalg.norm(cA[:, :2] - cB[:, :2], dim=1)
    rel0 = torch.linalg.norm(P_A.double().mean(1)[:, :2] - P_B.double().mean(1)[:, :2], dim=1)
    spread = (sep - rel0).abs()
    assert 0.01 < float(spread.mean()) < 0.05
    with pytest.raises(H2AError, match="origin_jitter_m"):
        AugmentConfig(origin_jitter_m=-0.01).validate()
