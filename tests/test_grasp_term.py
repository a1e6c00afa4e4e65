"""The grasp term of S (steering.compose.grasp_miss) judges grasps with the hand's own geometry.

Regressions: HangMugTree S1 seed 0 chose a mug grasp 1 cm off the mug's axis (the pads touched the wall
with one edge and the squeeze worked the mug out of the hand during the carry), and seed 1 one whose palm
hit the rim (the old palm box sat 4.6–7.6 cm behind the TCP; the Franka palm's face is 2.3 cm behind it);
PrepareTable S1 seed 0 one across the cookie box's corner. The old term passed all three.
"""

import dataclasses
import types

import numpy as np
import pytest

from h2a_drake.grasping.hands import PandaHand, WideGripper
from h2a_drake.planning.assembly import AGENT_OBJECT
from h2a_drake.steering.compose import GraspTermParams, grasp_miss, opening_column

VOXEL = 0.005  # perception's voxel grid


def _voxelised(points: np.ndarray) -> np.ndarray:
    keys = np.floor(points / VOXEL).astype(np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    out = np.zeros((inverse.max() + 1, 3))
    np.add.at(out, inverse, points)
    return out / np.bincount(inverse)[:, None]


def _mug_cloud(radius=0.034, wall=0.004, height=0.095) -> np.ndarray:
    """A mug's surface (outer and inner wall, rim), body frame: bottom centre at the origin, +z up."""
    rng = np.random.default_rng(0)
    phi = rng.uniform(0, 2 * np.pi, 30000)
    z = rng.uniform(0.0, height, 30000)
    r = np.where(rng.uniform(size=30000) < 0.5, radius, radius - wall)
    side = np.c_[r * np.cos(phi), r * np.sin(phi), z]
    rr = rng.uniform(radius - wall, radius, 3000)
    pr = rng.uniform(0, 2 * np.pi, 3000)
    rim = np.c_[rr * np.cos(pr), rr * np.sin(pr), np.full(3000, height)]
    return _voxelised(np.vstack([side, rim]))


def _box_cloud(size=(0.04, 0.10, 0.07)) -> np.ndarray:
    rng = np.random.default_rng(1)
    sx, sy, sz = size
    pts = []
    for axis in range(3):
        for sign in (-1, 1):
            p = rng.uniform(-0.5, 0.5, (8000, 3)) * size
            p[:, axis] = 0.5 * sign * size[axis]
            pts.append(p)
    P = np.vstack(pts)
    P[:, 2] += 0.5 * sz
    return _voxelised(P[P[:, 2] > 0.002])  # the bottom face is not seen


def _top_grasp(p, closing_yaw_deg: float, tilt_deg: float = 0.0) -> np.ndarray:
    """X_WE of a grasp from above at p: the fingers close horizontally along yaw, the approach tilted by
    tilt about the closing axis."""
    yaw, tilt = np.radians(closing_yaw_deg), np.radians(tilt_deg)
    y = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    h = np.cross(y, [0.0, 0.0, 1.0])  # horizontal, perpendicular to the closing axis
    z = np.cos(tilt) * np.array([0.0, 0.0, -1.0]) + np.sin(tilt) * h
    X = np.eye(4)
    X[:3, :3] = np.c_[np.cross(y, z), y, z]
    X[:3, 3] = p
    return X


def _miss(cloud: np.ndarray, grasps: list, params=GraspTermParams()) -> np.ndarray:
    """grasp_miss of agent–object segments that approach each grasp 8 cm along its z_E (16 poses)."""
    X = np.stack(grasps)
    path = np.repeat(X[:, None], 16, axis=1)
    back = np.linspace(0.08, 0.0, 16)
    path[..., :3, 3] -= back[None, :, None] * X[:, None, :3, 2]
    assembly = types.SimpleNamespace(num_particles=len(grasps), X_WE=[path],
                                     segments=[types.SimpleNamespace(kind=AGENT_OBJECT, tool="tool")])
    return grasp_miss(assembly, {"tool": cloud}, params)


def test_mug_grasp_must_be_centred_on_the_axis_and_clear_of_the_rim():
    mug = _mug_cloud()
    below_rim = 0.095 - 0.009
    centred = _top_grasp([0.0, 0.0, below_rim], 30.0)
    pitched = _top_grasp([0.0, 0.0, 0.095 - 0.010], 30.0, tilt_deg=30.0)  # the privileged solver's rim grasp
    h = np.array([-np.sin(np.radians(30.0)), np.cos(np.radians(30.0)), 0.0])  # ⟂ to the closing axis
    off_axis = _top_grasp(1.0e-2 * h + [0.0, 0.0, below_rim], 30.0)  # HangMugTree S1 seed 0
    deep = _top_grasp([0.0, 0.0, 0.095 - 0.028], 30.0)  # the palm's face 0.5 cm below the rim
    closes_on_air = _top_grasp([0.0, 0.0, 0.13], 30.0)
    m_centred, m_pitched, m_off, m_deep, m_air = _miss(mug, [centred, pitched, off_axis, deep, closes_on_air])
    assert m_centred < 0.2 and m_pitched < 0.2
    assert m_off > 0.8, "pads 1 cm off the mug's axis touch it with one edge"
    assert m_deep > 0.8, "the palm hits the rim"
    assert m_air > 0.9


def test_box_grasp_across_its_width_not_its_corner():
    box = _box_cloud()
    across = _top_grasp([0.0, 0.0, 0.06], 0.0)  # closing along the 4 cm side
    yawed = _top_grasp([0.0, 0.0, 0.06], 10.0)  # verified grasps are ~10° off and hold
    corner = _top_grasp([0.017, 0.034, 0.06], 57.0)  # PrepareTable S1 seed 0
    lengthwise = _top_grasp([0.0, 0.0, 0.06], 90.0)  # 10 cm: wider than the hand opens
    m_across, m_yawed, m_corner, m_long = _miss(box, [across, yawed, corner, lengthwise])
    assert m_across < 0.2 and m_yawed < 0.3
    assert m_corner > 0.8
    assert m_long > 0.9


def test_grasp_term_uses_the_named_hand():
    # The wide gripper opens 14 cm: the cookie box lengthwise fits between its fingers.
    box = _box_cloud()
    lengthwise = _top_grasp([0.0, 0.0, 0.06], 90.0)
    (m,) = _miss(box, [lengthwise], GraspTermParams(hand="wide"))
    assert m < 0.3


def test_panda_palm_is_its_capsule_not_its_bounding_box():
    hand = PandaHand()
    # Face 2.34 cm behind the TCP on the axis.
    assert not hand.palm_contains(np.array([0.0, 0.0, -0.022]))
    assert hand.palm_contains(np.array([0.0, 0.0, -0.025]))
    # A rim point beside a pitched grasp: inside the box, outside the cylinder.
    p = np.array([0.029, 0.0, -0.0257])
    lo, hi = np.array(hand.geometry.palm_lo), np.array(hand.geometry.palm_hi)
    assert np.all((p > lo) & (p < hi)) and not hand.palm_contains(p)
    # Beyond the cylinder's ends the end spheres.
    assert hand.palm_contains(np.array([0.0, 0.11, -0.05])) and not hand.palm_contains(np.array([0.0, 0.13, -0.05]))
    # A hand without a capsule: its box.
    assert WideGripper().palm_contains(np.array([0.03, 0.08, -0.13]))
    # Fingers: beside the pad face, not between the pads.
    assert hand.fingers_contain(np.array([0.0, 0.045, 0.0]), 0.08)
    assert not hand.fingers_contain(np.array([0.0, 0.035, 0.0]), 0.08)


def test_grasp_term_far_from_the_cloud_is_a_miss():
    (m,) = _miss(_mug_cloud(), [_top_grasp([0.3, 0.0, 0.05], 0.0)])
    assert m == pytest.approx(1.0)


def test_fingers_on_the_flank_of_the_mug_are_a_miss():
    # HangMugTree S1 seed 0 (session 4): the TCP on the rim's far edge, the fingers closing along the rim's
    # tangent, so that they land on the outer wall's flanks where it faces them at 60–80°. The contact band
    # there is too narrow in x to fit, and the old term skipped the contact test: it scored 0.03 and the
    # mug turned out of the closing hand.
    mug = _mug_cloud()
    on_rim = 0.095 - 0.006
    tangent = _top_grasp([-0.038, 0.0, on_rim], 90.0)
    tangent_tilted = _top_grasp([-0.0326, 0.0, on_rim], 90.0, tilt_deg=17.0)
    centred = _top_grasp([0.0, 0.0, on_rim], 90.0)
    m_tangent, m_tilted, m_centred = _miss(mug, [tangent, tangent_tilted, centred])
    assert m_tangent > 0.8 and m_tilted > 0.8
    assert m_centred < 0.2


def test_a_pour_keeps_the_cups_opening_clear_of_the_palm():
    """PourInBowl S1 seeds 0-1 (session 6) chose top grasps whose palm stood 0.85-1.1 cm above the cup's cloud:
    they held, tilted the cup 93-100° and kept 11-13 of 20 spheres (1.4 cm) in it; grasps 1.35-1.5 cm up
    poured. The hold is as good either way, so only the task's opening clearance tells them apart."""
    cup = _mug_cloud(radius=0.033, height=0.09)
    top = cup[:, 2].max()
    palm_face = 0.023  # the Franka palm's lowest line behind the TCP
    grasps = [_top_grasp([0.0, 0.0, top + gap - palm_face], 30.0) for gap in (0.010, 0.015)]

    def miss(clearance):
        X = np.stack(grasps)
        path = np.repeat(X[:, None], 16, axis=1)
        path[..., :3, 3] -= np.linspace(0.08, 0.0, 16)[None, :, None] * X[:, None, :3, 2]
        assembly = types.SimpleNamespace(num_particles=2, X_WE=[path], segments=[
            types.SimpleNamespace(kind=AGENT_OBJECT, tool="cup", name="grasp")])
        return grasp_miss(assembly, {"cup": cup}, GraspTermParams(), {"grasp": clearance} if clearance else None)

    assert np.all(miss(0.0) < 0.05)  # both hold
    low, high = miss(0.014)
    assert low > 0.9 and high < 0.05
    # The column sits on the opening: inside the rim, from the cloud's top up to the clearance.
    column = opening_column(cup, 0.014)
    r = np.hypot(column[:, 0], column[:, 1])
    assert r.max() < 0.033 - 0.004 and column[:, 2].min() > top and column[:, 2].max() < top + 0.014
    assert len(opening_column(cup, 0.0)) == 0


def test_pour_in_bowl_asks_for_a_spheres_diameter_above_the_opening():
    from h2a_drake.app import AppConfig, load_priors
    from h2a_drake.config import load_scenario
    from h2a_drake.paths import REPO_ROOT

    scenario = load_scenario(REPO_ROOT / "diagrams" / "pour_in_bowl.scenarios.yaml", "S1")
    phases, _ = load_priors(AppConfig(), scenario)
    grasp = next(ph for ph in phases if ph.kind == AGENT_OBJECT)
    assert grasp.opening_clearance == pytest.approx(2.0 * scenario.task_params.particle_radius)
    hang = load_scenario(REPO_ROOT / "diagrams" / "hang_mug_tree.scenarios.yaml", "S1")
    assert all(ph.opening_clearance == 0.0 for ph in load_priors(AppConfig(), hang)[0])


def test_a_grasp_whose_palm_is_in_the_tool_is_backed_off_along_its_approach_until_the_palm_clears_it():
    """Γ's palm back-off (palm_clearance_shift): PrepareTable OOD's deep bowl had the grasp prior's TCP 2.4–3.4 cm
    under the rim, the palm in it."""
    from h2a_drake.steering.compose import palm_clearance_shift

    mug, params = _mug_cloud(), GraspTermParams()
    hand = PandaHand()
    deep = _top_grasp([0.0, 0.0, 0.095 - 0.028], 30.0)  # the palm's face 0.5 cm below the rim
    centred = _top_grasp([0.0, 0.0, 0.095 - 0.009], 30.0)
    buried = _top_grasp([0.0, 0.0, 0.095 - 0.060], 30.0)  # the palm 3.7 cm in: more than the 2 cm allowed
    shift = palm_clearance_shift(np.stack([deep, centred, buried]), mug, params)
    assert shift[1] == 0.0 and shift[2] == 0.0
    assert 0.0 < shift[0] <= PandaHand.palm_backoff == 0.02
    assert shift[0] / params.palm_backoff_step == pytest.approx(round(shift[0] / params.palm_backoff_step))

    def palm_hits(X, s) -> bool:
        p = X[:3, 3] - s * X[:3, 2]
        return bool(hand.palm_contains((mug - p) @ X[:3, :3], params.palm_margin).any())

    assert palm_hits(deep, 0.0) and not palm_hits(deep, shift[0])
    assert palm_hits(deep, shift[0] - params.palm_backoff_step)  # the least step that clears it
    backed = deep.copy()
    backed[:3, 3] -= shift[0] * deep[:3, 2]
    assert _miss(mug, [deep])[0] > 0.8 and _miss(mug, [backed])[0] < 0.2
    assert np.all(palm_clearance_shift(np.stack([deep]), mug, dataclasses.replace(params, palm_backoff=0.0)) == 0)
    # The wide gripper (its palm 7.5 cm behind the TCP) is never backed off unless asked.
    wide = GraspTermParams(hand="wide")
    wide_deep = deep.copy()
    half, radius, zc = PandaHand.geometry.palm_capsule
    deeper = -WideGripper.geometry.palm_hi[2] - -(zc + radius)  # how much farther behind the TCP the wide palm is
    wide_deep[:3, 3] += deeper * deep[:3, 2]  # the wide palm's face as far in the rim as the Panda's was
    assert WideGripper.palm_backoff == 0.0 and palm_clearance_shift(wide_deep[None], mug, wide)[0] == 0.0
    assert palm_clearance_shift(wide_deep[None], mug, dataclasses.replace(wide, palm_backoff=0.02))[0] > 0.0
