"""τ^e, augmentation, the D_ro files and the gen-grasps pipeline."""

import json

import numpy as np
import pytest

from h2a_drake.errors import H2AError
from h2a_drake.grasping.dataset import (
    H,
    approach_trajectory,
    augment,
    graspgen_dict,
    iter_samples,
    load_dro,
    random_rigid_transforms,
    write_dro,
)
from h2a_drake.grasping.hands import get_hand
from h2a_drake.grasping.sampling import frames_from_axes


def _grasps(k=5, seed=0):
    rng = np.random.default_rng(seed)
    y = rng.normal(size=(k, 3))
    z = rng.normal(size=(k, 3))
    return frames_from_axes(rng.uniform(-0.05, 0.05, (k, 3)), y, z)


def test_approach_trajectory_runs_from_pregrasp_to_grasp():
    X = _grasps()
    tau = approach_trajectory(X, 0.08)
    assert tau.shape == (5, H, 4, 4)
    assert np.allclose(tau[:, -1], X)
    assert np.allclose(tau[:, 0, :3, 3], X[:, :3, 3] - 0.08 * X[:, :3, 2])
    assert np.allclose(tau[:, :, :3, :3], X[:, None, :3, :3])
    steps = np.linalg.norm(np.diff(tau[:, :, :3, 3], axis=1), axis=2)
    assert np.allclose(steps, 0.08 / (H - 1))


def test_augmentation_keeps_the_object_grasp_relation_exact():
    rng = np.random.default_rng(1)
    P = rng.uniform(-0.05, 0.05, (300, 3))
    tau = approach_trajectory(_grasps(4, 2))
    for rotation in ("so3", "yaw"):
        for T in random_rigid_transforms(3, rng, rotation=rotation, translation=0.5):
            assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3)) and np.linalg.det(T[:3, :3]) == pytest.approx(1)
            P2, tau2 = augment(P, tau, T)
            assert not np.allclose(P2, P)
            # Every cloud point seen from every τ^e pose is unchanged.
            for k in range(len(tau)):
                for h in (0, H - 1):
                    before = (P - tau[k, h, :3, 3]) @ tau[k, h, :3, :3]
                    after = (P2 - tau2[k, h, :3, 3]) @ tau2[k, h, :3, :3]
                    assert np.max(np.abs(before - after)) < 1e-12
    yaw = random_rigid_transforms(4, rng, rotation="yaw")
    assert np.allclose(yaw[:, 2, :3], [0, 0, 1])
    with pytest.raises(H2AError):
        random_rigid_transforms(1, rng, rotation="quaternions")


def test_dro_round_trip_and_graspgen(tmp_path):
    rng = np.random.default_rng(3)
    X = _grasps(3)
    P = rng.uniform(-0.05, 0.05, (64, 3))
    T = random_rigid_transforms(2, rng)
    path = tmp_path / "dro" / "cup.npz"
    write_dro(path, P_A=P, X_AE=approach_trajectory(X), width=[0.01, 0.02, 0.03], width_open=[0.03, 0.04, 0.05],
              kind=[0, 0, 2], candidate=[0, 4, 7], meta={"object": "cup", "hand": "panda"}, T_aug=T)
    d = load_dro(path)
    assert d["X_AE"].shape == (3, H, 4, 4) and d["X_AE"].dtype == np.float32 and d["P_A"].shape == (64, 3)
    assert d["meta"]["object"] == "cup" and d["meta"]["H"] == H
    samples = list(iter_samples(d))
    assert len(samples) == 3
    assert np.allclose(samples[1][0], P @ T[0, :3, :3].T + T[0, :3, 3], atol=1e-6)
    with pytest.raises(H2AError):
        load_dro(tmp_path / "missing.npz")

    hand = get_hand("panda")
    gg = graspgen_dict("cup/cup.obj", X, [True, False, True], hand.X_EBase)
    T_base = np.array(gg["grasps"]["transforms"])
    assert gg["object"] == {"file": "cup/cup.obj", "scale": 1.0}
    assert gg["grasps"]["object_in_gripper"] == [True, False, True]
    # The base link (panda_hand) is 10.34 cm behind the TCP along the approach.
    assert np.allclose(T_base[:, :3, 3], X[:, :3, 3] - 0.1034 * X[:, :3, 2])
    json.dumps(gg)


def test_gen_grasps_writes_and_resumes(tmp_path):
    from h2a_drake.cli import main
    from h2a_drake.grasping.generate import GenConfig, generate

    out = tmp_path / "run"
    argv = ["gen-grasps", "--objects", "cookie_box", "--n", "2", "--out", str(out), "--jobs", "1", "--quiet",
            "--augment", "2", "--points", "256"]
    assert main(argv) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    o = manifest["objects"]["cookie_box"]
    assert o["candidates"] == 2 and sum(o["reasons"].values()) == 2
    d = load_dro(out / "dro" / "cookie_box.npz")
    assert d["X_AE"].shape == (o["verified"], H, 4, 4) and d["P_A"].shape == (256, 3) and len(d["T_aug"]) == 2
    gg = json.loads((out / "graspgen" / "cookie_box.json").read_text())
    assert len(gg["grasps"]["transforms"]) == 2 and sum(gg["grasps"]["object_in_gripper"]) == o["verified"]
    # Resume: nothing left to simulate; other settings in the same folder are refused.
    config = GenConfig(objects=("cookie_box",), n=2, augment=2, points=256)
    assert generate(config, out, jobs=1, progress=False)["timing"]["verified_this_run"] == 0
    with pytest.raises(H2AError):
        generate(GenConfig(objects=("cookie_box",), n=3, augment=2, points=256), out, jobs=1, progress=False)
    assert main(["gen-grasps", "--objects", "cookie_box,unicorn", "--n", "2", "--out", str(tmp_path / "x"),
                 "--quiet"]) == 2


def test_full_approach_opening_samples_only_grasps_the_open_hand_reaches(tmp_path):
    """The app's Executor approaches every grasp with the fingers fully open. A cup's rim pinch (contact width
    4 mm) clears the cup at 2.4 cm open but puts the inner finger into the far wall at 8 cm: ``contact`` data
    holds such grasps, ``full`` data none, and records the opening it was verified at."""
    from h2a_drake.assets.objects import sample_points
    from h2a_drake.grasping.generate import GenConfig, _candidates_path, _sample_task

    hand = get_hand("panda")
    cloud = sample_points("cup", 4000, seed=3)

    def blocked_at_full_open(config):
        _sample_task((tmp_path / config.approach_open, config, "cup"))
        with np.load(_candidates_path(tmp_path / config.approach_open, "cup")) as f:
            X, width_open = f["X_AE"], f["width_open"]
        tau = approach_trajectory(X, config.approach_distance)
        R, p = tau[..., :3, :3], tau[..., :3, 3]
        P_E = np.matmul(cloud, R) - np.matmul(p[:, :, None], R)
        return hand.fingers_contain(P_E, hand.max_width).any(axis=(1, 2)), width_open

    blocked, width_open = blocked_at_full_open(GenConfig(objects=("cup",), n=24))
    assert blocked.sum() >= 3 and width_open.min() < 0.05
    blocked, width_open = blocked_at_full_open(GenConfig(objects=("cup",), n=24, approach_open="full"))
    assert not blocked.any() and np.allclose(width_open, hand.max_width)
    with pytest.raises(H2AError, match="approach-open"):
        GenConfig(approach_open="wide").validate()


def test_gen_grasps_refuses_an_unknown_approach_opening(tmp_path, capsys):
    from h2a_drake.cli import main

    with pytest.raises(SystemExit) as e:
        main(["gen-grasps", "--objects", "cup", "--n", "2", "--out", str(tmp_path / "x"), "--approach-open", "wide"])
    assert e.value.code == 2
    assert "--approach-open: invalid choice: 'wide'" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_grasp_dataset_merges_folders_into_one_group_per_object(tmp_path):
    """A second gen-grasps run for an object whose grasps are rare adds to that object's group."""
    from h2a_drake.cli import main
    from h2a_drake.priors.dataset import load_dataset

    rng = np.random.default_rng(0)
    for folder, obj, k in (("a", "cup", 5), ("a", "bowl_wide", 2), ("b", "bowl_wide", 8)):
        P = rng.uniform(-0.05, 0.05, (64, 3))
        write_dro(tmp_path / folder / "dro" / f"{obj}.npz", P_A=P, X_AE=approach_trajectory(_grasps(k, seed=k)),
                  width=np.full(k, 0.02), width_open=np.full(k, 0.08), kind=np.zeros(k, int),
                  candidate=np.arange(k), meta={"object": obj, "hand": "panda"})
    assert main(["grasp-dataset", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "ds")]) == 0
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    groups = [s["group"] for s in manifest["samples"]]
    assert groups.count("cup") == 5 and groups.count("bowl_wide") == 10
    assert load_dataset(tmp_path / "ds", num_points=16, kind="agent_object").X.shape[0] == 15
    # a folder with no D_ro files among them is named
    (tmp_path / "empty").mkdir()
    assert main(["grasp-dataset", str(tmp_path / "a"), str(tmp_path / "empty"), "--out", str(tmp_path / "d2")]) == 2
    assert not (tmp_path / "d2").exists()
