"""Extraction on a small SYNTHETIC rendered demo, the CLI, dataset build, pictures and bad input."""

import json
import shutil

import cv2
import numpy as np
import pytest

from h2a_drake.cli import main
from h2a_drake.errors import H2AError
from h2a_drake.video.demos import DemoParams, make_demos
from h2a_drake.video.extract import extract
from h2a_drake.video.geometry import invert_transforms, pose_errors
from h2a_drake.video.tracking import Tracks2D

pytestmark = pytest.mark.slow  # renders an 80-frame demo once (~10 s) and extracts it several times


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demos")
    params = DemoParams(n_frames=80, width=320, height=240, focal=307.5)
    e = make_demos("pour_in_bowl", ["S1"], 1, out, params, seed=2, show_progress=False)[0]
    prompt = json.loads((out / e["prompt"]).read_text())
    return out, e, prompt


def test_extraction_matches_ground_truth(demo, tmp_path):
    out, e, prompt = demo
    # extraction never reads ground truth: move it away first
    gt_path = tmp_path / "gt.npz"
    shutil.move(out / e["ground_truth"], gt_path)
    try:
        ex = extract(out / e["recording"], prompt["tool"], prompt["target"])
    finally:
        shutil.move(gt_path, out / e["ground_truth"])
    gt = np.load(out / e["ground_truth"])
    motion = gt["X_WA"] @ invert_transforms(gt["X_WA"][0])
    rot, tr = pose_errors(ex.fit.X_W_smooth, motion, ex.X_WA0[:3, 3])
    # half resolution and double speed make this harder than the benchmark's 640x480, 150-frame demos
    # (target there: 2 deg / 5 mm); here a loose bound that still catches a broken pipeline
    assert np.median(rot) < 6.0 and np.median(tr) < 0.005
    # X_BA is consistent with the fitted motion and the two object frames
    np.testing.assert_allclose(ex.X_BA_all, invert_transforms(ex.X_WB) @ ex.fit.X_W_smooth @ ex.X_WA0, atol=1e-9)
    # the pour scenario ends the interaction at the held pour (trim_end_still_s): after the hold starts,
    # before the un-tilting retreat is well under way
    seg = dict(zip(gt["segment_names"].tolist(), gt["segment_starts"].tolist()))
    assert seg["hold"] <= ex.frames[-1] <= seg["retreat"] + 4 and len(ex.X_BA) == len(ex.frames)
    # the clouds are the objects: sizes of a cup and a bowl, centred in their frames
    # P_A in A: the cloud's centroid in x, y, its bottom (2% height quantile) at z = 0 (fitting.CLOUD_FRAME)
    assert 0.04 < np.ptp(ex.P_A[:, 2]) < 0.12 and np.abs(ex.P_A[:, :2].mean(0)).max() < 1e-6
    assert abs(np.quantile(ex.P_A[:, 2], 0.02)) < 1e-6
    assert 0.08 < np.ptp(ex.P_B[:, 0]) < 0.22
    # the target frame sits near the true bowl (its visible centroid is up and towards the camera)
    assert np.linalg.norm(ex.X_WB[:2, 3] - gt["X_WB"][:2, 3]) < 0.06


def test_cli_extract_writes_outputs(demo, tmp_path):
    out, e, prompt = demo
    traj = tmp_path / "traj.npz"
    rc = main(["extract", str(out / e["recording"]), "--tool", prompt["tool"], "--target", prompt["target"],
               "--out", str(traj), "--plot", str(tmp_path / "fit.png"), "--replay", str(tmp_path / "replay.html")])
    assert rc == 0
    d = np.load(traj)
    assert d["X_BA"].shape[1:] == (4, 4) and d["P_A"].shape[1] == 3 and bool(d["synthetic"])
    assert float(d["trim_threshold_m"]) == pytest.approx(0.18)  # from the scenario's task_params
    assert (tmp_path / "fit.png").stat().st_size > 10000
    html = (tmp_path / "replay.html").read_text()
    assert "<html" in html.lower() and len(html) > 10000


def test_too_few_tracks_names_frame(demo):
    out, e, prompt = demo

    class FewTracks:  # a plug-in tracker that loses all but two tracks from frame 7 on
        def track(self, grays, masks):
            T = grays.shape[0]
            ys, xs = np.nonzero(cv2.erode(masks[0].astype(np.uint8), np.ones((9, 9), np.uint8)))
            pick = np.linspace(0, len(xs) - 1, 10).astype(int)
            uv = np.repeat(np.column_stack([xs[pick], ys[pick]])[None].astype(float), T, axis=0)
            vis = np.ones((T, 10), bool)
            vis[7:, 2:] = False
            return Tracks2D(uv=np.where(vis[..., None], uv, np.nan), visible=vis)

    with pytest.raises(H2AError, match=r"synthetic_pour_in_bowl_S1_0002\.mcap: frame 7: only [0-2] visible tool tracks"):
        extract(out / e["recording"], prompt["tool"], prompt["target"], tracker=FewTracks())


def test_lost_tool_mask_names_frame(demo):
    out, e, prompt = demo
    from h2a_drake.video.segmentation import GrabCutSegmenter

    class Losing(GrabCutSegmenter):
        n = 0

        def update(self, rgb, depth):
            self.n += 1
            return np.zeros(depth.shape, bool) if self.n == 5 else super().update(rgb, depth)

    with pytest.raises(H2AError, match=r"\.mcap: frame 5: tool mask is empty"):
        extract(out / e["recording"], prompt["tool"], prompt["target"], segmenter_factory=lambda K: Losing())


def test_cli_bad_input_one_line_no_output(demo, tmp_path, capsys):
    out, e, prompt = demo
    data = (out / e["recording"]).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 3])
    traj = tmp_path / "t.npz"
    rc = main(["extract", str(cut), "--tool", prompt["tool"], "--target", prompt["target"], "--out", str(traj)])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and not traj.exists() and list(tmp_path.iterdir()) == [cut]
    assert err.count("\n") == 0 and "cut.mcap" in err and "frame" in err
    rc = main(["extract", str(out / e["recording"]), "--tool", "box:1,1,2", "--target", prompt["target"],
               "--out", str(traj)])
    assert rc != 0 and not traj.exists()
    capsys.readouterr()
    rc = main(["extract", str(out / e["recording"]), "--tool", prompt["tool"], "--target", prompt["target"],
               "--out", str(traj), "--trim-end-still", "-1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--trim-end-still" in err[0] and not traj.exists()


def test_dataset_build(demo, tmp_path):
    out, e, prompt = demo
    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(out / e["recording"], src / e["recording"])
    shutil.copy(out / e["prompt"], src / e["prompt"])
    (src / "broken.mcap").write_bytes((out / e["recording"]).read_bytes()[:5000])
    (src / "broken.prompt.json").write_text(json.dumps({"tool": prompt["tool"], "target": prompt["target"]}))
    rc = main(["dataset", "build", str(src), "--out", str(tmp_path / "ds"), "--jobs", "1"])
    assert rc == 1  # one recording failed
    manifest = json.loads((tmp_path / "ds" / "manifest.json").read_text())
    assert manifest["format"] == "h2a-prior-dataset" and manifest["kind"] == "object_object"
    assert [x["file"] for x in manifest["samples"]] == [manifest["meta"]["entries"][0]["file"]]
    (entry,) = manifest["meta"]["entries"]
    assert entry["task"] == "pour_in_bowl" and entry["variant"] == "S1" and entry["synthetic"]
    seg = dict(zip(*(np.load(out / e["ground_truth"])[k].tolist() for k in ("segment_names", "segment_starts"))))
    assert seg["hold"] <= entry["frames_kept"]["last"] <= seg["retreat"] + 4 and entry["frames_kept"]["count"] >= 1
    d = np.load(tmp_path / "ds" / entry["file"])
    assert d["X_BA"].shape == (entry["frames_kept"]["count"], 4, 4)
    failed = manifest["meta"]["failed"]
    assert failed[0]["source"].endswith("broken.mcap") and "frame" in failed[0]["error"]
    assert not (tmp_path / "ds" / "broken.npz").exists()


def test_object_cloud_keeps_a_tall_thin_target_whole_and_drops_strays():
    """A mug tree's points lie mostly on its base: the old median-distance filter cut the demos' trees 9-24 cm
    up, and most of their branches with them."""
    from h2a_drake.video.extract import _robust_cloud

    rng = np.random.default_rng(0)
    r, a = 0.08 * np.sqrt(rng.uniform(size=6000)), rng.uniform(0, 2 * np.pi, 6000)
    base = np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(0, 0.015, 6000)]
    a = rng.uniform(0, 2 * np.pi, 1500)
    post = np.c_[0.012 * np.cos(a), 0.012 * np.sin(a), rng.uniform(0.015, 0.4, 1500)]
    s = rng.uniform(0, 0.12, 300)
    branch = np.c_[0.012 + 0.866 * s, rng.normal(0, 0.002, 300), 0.3 + 0.5 * s]
    strays = rng.uniform(-1, 1, (20, 3)) * 0.05 + [0.4, 0.4, 0.3]
    P = np.concatenate([base, post, branch, strays, [[np.nan, 0, 0]]])
    kept = _robust_cloud(P, 100_000, rng)
    key = {tuple(p) for p in kept.round(9)}
    has = lambda Q: np.mean([tuple(q) in key for q in Q.round(9)])  # noqa: E731
    assert has(post[post[:, 2] > 0.3]) == 1.0 and has(branch) == 1.0 and has(base) == 1.0
    assert has(strays) == 0.0 and np.isfinite(kept).all()
    assert len(_robust_cloud(P, 500, rng)) == 500
