"""Prompt parsing, GrabCut + depth segmentation carried through a video, LK tracking and 3D lifting."""

import cv2
import numpy as np
import pytest

from h2a_drake.errors import H2AError
from h2a_drake.video.segmentation import GrabCutSegmenter, Sam2Segmenter, parse_prompt, segment_first_frame
from h2a_drake.video.tracking import LKParams, LucasKanadeTracker, backproject_mask, lift_tracks

H, W = 120, 160
K = np.array([[200.0, 0, 79.5], [0, 200.0, 59.5], [0, 0, 1]])


def _texture(shape, rng, base, amp=60, cell=4):
    noise = cv2.resize(rng.standard_normal((shape[0] // cell, shape[1] // cell)).astype(np.float32), shape[::-1],
                       interpolation=cv2.INTER_CUBIC)
    return np.clip(np.asarray(base, np.float32) + amp * noise[..., None], 0, 255).astype(np.uint8)


def _scene(T=12, shift=(2.0, 1.0), seed=0):
    """A red textured 40x30 square on a textured green-grey table at 0.9 m; the square is at 0.6 m and
    translates by ``shift`` pixels per frame. Returns rgb (T,H,W,3), depth (T,H,W), true masks."""
    rng = np.random.default_rng(seed)
    bg = _texture((H, W), rng, (90, 120, 90), 25)
    obj = _texture((30, 40), rng, (200, 40, 40), 50, cell=2)
    rgbs, depths, masks = [], [], []
    for t in range(T):
        x0, y0 = 30 + shift[0] * t, 40 + shift[1] * t
        A = np.float32([[1, 0, x0], [0, 1, y0]])
        patch = cv2.warpAffine(obj, A, (W, H), flags=cv2.INTER_LINEAR)
        m = cv2.warpAffine(np.ones((30, 40), np.uint8), A, (W, H), flags=cv2.INTER_NEAREST) > 0
        rgb = np.where(m[..., None], patch, bg)
        depth = np.where(m, 0.6, 0.9).astype(np.float32) + rng.normal(0, 0.001, (H, W)).astype(np.float32)
        rgbs.append(rgb)
        depths.append(depth)
        masks.append(m)
    return np.stack(rgbs), np.stack(depths), np.stack(masks)


def _iou(a, b):
    return (a & b).sum() / max((a | b).sum(), 1)


def test_parse_prompt():
    assert parse_prompt("box:1,2,30,40").values == (1, 2, 30, 40)
    assert parse_prompt(" point:5.5, 7 ").kind == "point"
    for bad in ("box:1,2,3", "circle:1,2", "box:5,5,5,9", "auto"):
        with pytest.raises(H2AError):
            parse_prompt(bad)


def test_grabcut_box_and_point_prompts_and_propagation():
    rgb, depth, masks = _scene()
    seg = GrabCutSegmenter(fx=K[0, 0])
    m0 = seg.start(rgb[0], depth[0], parse_prompt("box:26,36,73,73"))
    assert _iou(m0, masks[0]) > 0.9
    for t in range(1, len(rgb)):
        m = seg.update(rgb[t], depth[t])
    assert _iou(m, masks[-1]) > 0.85  # carried 22 px right, 11 down
    mp = GrabCutSegmenter(fx=K[0, 0]).start(rgb[0], depth[0], parse_prompt("point:50,55"))
    assert _iou(mp, masks[0]) > 0.85


def test_depth_consistency_rejects_background_of_same_colour():
    rgb, depth, masks = _scene(T=1)
    # paint a red strip on the table next to the object: same colour, 30 cm further away
    rgb = rgb.copy()
    rgb[0, 40:70, 70:80] = rgb[0, 45:75, 40:50]
    m = GrabCutSegmenter(fx=K[0, 0]).start(rgb[0], depth[0], parse_prompt("box:26,36,82,73"))
    assert m[40:70, 72:80].mean() < 0.1 and _iou(m, masks[0]) > 0.85


def test_empty_mask_names_where():
    class Empty:
        def start(self, rgb, depth, prompt):
            return np.zeros(depth.shape, bool)

    rgb, depth, _ = _scene(T=1)
    with pytest.raises(H2AError, match=r"rec\.mcap: frame 0: tool mask is empty"):
        segment_first_frame(Empty(), rgb[0], depth[0], parse_prompt("box:0,0,10,10"), "rec.mcap: frame 0", "tool")


def test_lk_tracks_follow_translation_and_die_outside_mask():
    rgb, depth, masks = _scene(T=10)
    grays = np.stack([cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in rgb])
    tr = LucasKanadeTracker(LKParams(max_tracks=80, mask_erode_px=3)).track(grays, masks)
    both = tr.visible[0] & tr.visible[-1]
    assert both.sum() > 12
    d = tr.uv[-1, both] - tr.uv[0, both]
    np.testing.assert_allclose(np.median(d, axis=0), [18.0, 9.0], atol=0.3)
    assert np.percentile(np.abs(d - [18.0, 9.0]), 90) < 0.5 and np.all(np.abs(d - [18.0, 9.0]) < 1.5)
    # a mask that shrinks to the left half kills the tracks on the right half, and re-seeding adds columns
    half = masks.copy()
    half[5:, :, :] &= np.arange(W)[None, None, :] < 55
    tr2 = LucasKanadeTracker(LKParams(max_tracks=80, mask_erode_px=3)).track(grays, half)
    right = tr2.visible[4] & (tr2.uv[4, :, 0] > 60)
    assert right.sum() > 5 and not tr2.visible[5:, right].any()
    assert np.all(tr2.uv[9, tr2.visible[9], 0] < 55)
    # no track comes back once it died: each track's visible frames are one contiguous run
    v = tr2.visible.astype(int)
    starts = np.diff(np.vstack([np.zeros((1, v.shape[1]), int), v]), axis=0) == 1
    assert starts.sum(0).max() == 1


def test_reseeding_adds_tracks_when_they_die():
    rgb, depth, masks = _scene(T=8, shift=(0.0, 0.0))
    grays = np.stack([cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in rgb])
    other, _, _ = _scene(T=8, shift=(0.0, 0.0), seed=5)  # the texture changes at frame 4: tracks die there
    grays[4:] = np.stack([cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in other[4:]])
    tr = LucasKanadeTracker(LKParams(max_tracks=60, mask_erode_px=3)).track(grays, masks)
    n0 = int(tr.visible[0].sum())
    assert n0 > 10 and not tr.visible[4, :n0].all() and tr.uv.shape[1] > n0 and tr.visible[7].sum() >= 0.5 * n0
    first = np.argmax(tr.visible, axis=0)
    assert np.any(first >= 4)


def test_lift_tracks_geometry_and_edge_rejection():
    T, M = 2, 3
    depth = np.full((T, 40, 50), 0.8, np.float32)
    depth[:, :, 30:] = 1.5  # a depth edge at column 30
    depth[1, 10, 10] = 0.0  # missing
    uv = np.array([[[10.0, 10.0], [29.0, 20.0], [40.0, 5.0]]] * T)
    vis = np.ones((T, M), bool)
    Kc = np.array([[100.0, 0, 25.0], [0, 100.0, 20.0], [0, 0, 1]])
    pts, v = lift_tracks(uv, vis, depth, Kc)
    assert v.tolist() == [[True, False, True], [False, False, True]]
    np.testing.assert_allclose(pts[0, 0], [(10 - 25) / 100 * 0.8, (10 - 20) / 100 * 0.8, 0.8])
    np.testing.assert_allclose(pts[0, 2], [(40 - 25) / 100 * 1.5, (5 - 20) / 100 * 1.5, 1.5])
    assert np.isnan(pts[1, 0]).all()
    bad = uv.copy()
    bad[1, 2] = np.nan
    with pytest.raises(H2AError, match="frame 1: tracker returned a non-finite position for visible track 2"):
        lift_tracks(bad, vis, depth, Kc)
    # uint16 millimetres give the same points
    pts_mm, _ = lift_tracks(uv, vis, (depth * 1000).astype(np.uint16), Kc)
    np.testing.assert_allclose(np.nan_to_num(pts_mm), np.nan_to_num(pts), atol=1e-6)
    cloud = backproject_mask(np.ones((40, 50), bool), depth[0], Kc, max_points=100)
    assert cloud.shape == (100, 3) and set(np.round(cloud[:, 2], 3)) <= {0.8, 1.5}


@pytest.mark.skipif(not Sam2Segmenter.available(), reason="sam2 is not installed")
def test_sam2_adapter_is_importable():
    assert Sam2Segmenter.available()


def _shaded_translation(T: int = 20, size: int = 160, seed: int = 0) -> np.ndarray:
    """A print texture moving +1 px/frame in x under a highlight sliding +2 px/frame: the shading of a turning
    object, which does not move with its surface."""
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.random((size, size)).astype(np.float32), (0, 0), 1.5)
    tex = (tex - tex.min()) / (tex.max() - tex.min())
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    frames = []
    for t in range(T):
        moving = cv2.warpAffine(tex, np.float32([[1, 0, 1.0 * t], [0, 1, 0]]), (size, size), flags=cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REFLECT)
        light = 0.35 + 0.65 * np.exp(-((xx - 60 - 2.0 * t) ** 2 + (yy - 80) ** 2) / (2 * 35.0**2))
        frames.append(np.clip(255 * (0.25 + 0.6 * moving) * light, 0, 255).astype(np.uint8))
    return np.stack(frames)


def test_local_contrast_normalisation_removes_the_shading_bias():
    grays = _shaded_translation()
    masks = np.ones(grays.shape, bool)
    moved = {}
    for sigma in (0.0, 3.0):
        tr = LucasKanadeTracker(LKParams(max_tracks=100, normalize_sigma_px=sigma, mask_erode_px=12)).track(grays, masks)
        ok = tr.visible[0] & tr.visible[-1]
        assert ok.sum() >= 50
        moved[sigma] = np.median(tr.uv[-1, ok, 0] - tr.uv[0, ok, 0])
    truth = len(grays) - 1
    assert abs(moved[0.0] - truth) > 0.2  # raw grey levels: the tracks are dragged along by the highlight
    assert abs(moved[3.0] - truth) < 0.05
