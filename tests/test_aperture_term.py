"""The aperture term of S (steering.compose.aperture_miss) and HangMugTree's handle aperture; the pour term.

Why it exists: on HangMugTree S1 (session 7) the hang prior's final particles put the handle 1.8–3.4 cm
from the ring's centre and S had no term that told a handle on the branch from one beside it.
"""

import types

import numpy as np
import pytest
from pydrake.math import RigidTransform

from h2a_drake.assets.objects import object_info
from h2a_drake.planning.assembly import AGENT_OBJECT, OBJECT_OBJECT
from h2a_drake.solvers.privileged_hang_mug_tree import hole_middle_x
from h2a_drake.steering.compose import (ApertureTermParams, aperture_insertion, aperture_miss, aperture_snap,
                                        shifted_clearance, snap_shifts)
from h2a_drake.tasks import get_task
from h2a_drake.tasks.base import Aperture
from h2a_drake.tasks.hang_mug_tree import Threading, branch_threading, handle_aperture
from h2a_drake.video.demos import handle_rest_point

H = 16


def _pose(p) -> np.ndarray:
    X = np.eye(4)
    X[:3, 3] = p
    return X


def _rod(x: float, z: float, radius=0.0045, length=0.2, n=4000) -> np.ndarray:
    """A branch's surface along +y from y = -0.1, its axis at (x, ·, z)."""
    rng = np.random.default_rng(1)
    a, y = rng.uniform(0, 2 * np.pi, n), rng.uniform(-0.1, length - 0.1, n)
    return np.c_[x + radius * np.cos(a), y, z + radius * np.sin(a)]


def _assembly(body_ends: list, X_W_body0: np.ndarray, X_W_cloud0: np.ndarray):
    """The mug's agent–object then object–object segment, ending with its body at each of ``body_ends``
    (one particle each; the segment slides onto it along the test's branch from beyond its tip)."""
    X_AE = _pose([0.0, 0.0, 0.12])
    paths = []
    for B_end in body_ends:
        A_end = B_end @ np.linalg.inv(X_W_body0) @ X_W_cloud0  # the cloud frame where the body ends at B_end
        paths.append(np.stack([_pose([0.0, 0.15 * (1 - s), 0.0]) @ A_end for s in np.linspace(0, 1, H)]))
    X_WA = np.stack(paths)
    X_WE = X_WA @ X_AE
    M = len(body_ends)
    segments = [types.SimpleNamespace(name="grasp", kind=AGENT_OBJECT, tool="mug", target=None),
                types.SimpleNamespace(name="hang", kind=OBJECT_OBJECT, tool="mug", target="tree")]
    return types.SimpleNamespace(num_particles=M, segments=segments, X_WE=[X_WE[:, :1].repeat(H, 1), X_WE],
                                 grasps={"mug": np.repeat(X_AE[None], M, axis=0)})


def test_the_handle_aperture_is_the_hole_between_ring_and_body():
    info = object_info("mug")
    ap = handle_aperture("mug")
    c = np.asarray(info.handle_center)
    hole = np.array([hole_middle_x(info), 0.0, c[2]])
    inside_body = np.array([info.outer_radius - 0.005, 0.0, c[2]])
    beyond_ring = np.array([c[0] + info.handle_radius + 0.003, 0.0, c[2]])
    off_plane = hole + [0.0, ap.half_thickness + 0.002, 0.0]
    assert ap.contains(np.stack([hole, inside_body, beyond_ring, off_plane])).tolist() == [True, False, False, False]
    # the body: inside the mug's wall (beyond the tolerance), not in the hole, not above the rim
    above_rim = np.array([0.0, 0.0, info.rim_height + 0.004])
    assert ap.in_body(np.stack([hole, inside_body, above_rim]), 0.003).tolist() == [False, True, False]
    assert not Aperture((0, 0, 0), (0, 1, 0), 0.02, 0.01).in_body(inside_body).any()  # no body declared
    assert get_task("hang_mug_tree").apertures(types.SimpleNamespace(object=lambda n: types.SimpleNamespace(
        model="mug"))) == {"hang": ap}
    assert get_task("pour_in_bowl").apertures(None) == {}
    with pytest.raises(ValueError, match="unit vector"):
        Aperture((0, 0, 0), (0, 2, 0), 0.02, 0.01)
    with pytest.raises(ValueError, match="positive height"):
        Aperture((0, 0, 0), (0, 1, 0), 0.02, 0.01, body_radius=0.03)


def test_a_branch_through_the_handle_passes_one_beside_it_through_its_ring_or_its_body_misses():
    info = object_info("mug")
    rod_x, rod_z = 0.60, 0.30
    tree = _rod(rod_x, rod_z)
    q = handle_rest_point(info, 0.0045, (0.0, 1.0, 0.0))  # where a hung mug's handle rests on a branch along y
    B_on = _pose([rod_x - q[0], 0.02, rod_z - q[2]])
    cases = {
        "on": B_on,
        "on the ring": _pose([0, 0, -0.012]) @ B_on,  # the mug 12 mm lower: the branch in the ring's tube
        "into the body": _pose([0.03, 0, 0]) @ B_on,  # the branch 3 cm further in: through the mug's wall
        # 1.5 cm further in: still through the hole, but 8 mm into the wall too (S1 seed 101, session 10)
        "through the hole and the wall": _pose([0.015, 0, 0]) @ B_on,
        "beside the ring": _pose([-0.035, 0, 0]) @ B_on,  # the handle's ring passes outside the branch
        "past the tip": _pose([0, 0.2, 0]) @ B_on,  # the branch ends before the handle
    }
    X_W_body0 = _pose([0.4, 0.2, 0.0])
    X_W_cloud0 = _pose([0.41, 0.2, 0.012])  # the cloud frame: centroid leans to the handle, above the table
    assembly = _assembly(list(cases.values()), X_W_body0, X_W_cloud0)
    miss = aperture_miss(assembly, {"mug": np.zeros((0, 3)), "tree": tree}, {"mug": X_W_cloud0, "tree": np.eye(4)},
                         {"mug": X_W_body0, "tree": np.eye(4)}, {"hang": handle_aperture("mug")},
                         ApertureTermParams())
    assert dict(zip(cases, miss.round(3).tolist())) == {"on": 0.0, "on the ring": 1.0, "into the body": 1.0,
                                                       "through the hole and the wall": 1.0,
                                                       "beside the ring": 1.0, "past the tip": 1.0}
    # The success predicate agrees, but for the rod inside the ring (it only asks for the hole's outline):
    # a tree whose one branch is that rod threads the handle in "on" and "on the ring".
    tree_info = types.SimpleNamespace(branches=(types.SimpleNamespace(root=(rod_x, -0.1, rod_z), direction=(0, 1, 0),
                                                                      length=0.2),))
    threaded = [branch_threading(RigidTransform(B), RigidTransform(), info, tree_info, 0).threaded
                for B in cases.values()]
    assert threaded == [True, True, False, True, False, False]
    assert isinstance(branch_threading(RigidTransform(B_on), RigidTransform(), info, tree_info, 0), Threading)


def test_the_snap_moves_a_hang_rigidly_to_where_the_branch_has_room_in_the_hole():
    """Γ's aperture snap: each hang moves, in the handle's plane, to where it passes with the most clearance."""
    info = object_info("mug")
    rod_x, rod_z = 0.60, 0.30
    tree = _rod(rod_x, rod_z)
    q = handle_rest_point(info, 0.0045, (0.0, 1.0, 0.0))
    B_on = _pose([rod_x - q[0], 0.02, rod_z - q[2]])  # resting on the top of the hole
    cases = {"on": B_on, "through the hole and the wall": _pose([0.015, 0, 0]) @ B_on,
             "on the ring": _pose([0, 0, -0.012]) @ B_on, "past the tip": _pose([0, 0.2, 0]) @ B_on}
    X_W_body0, X_W_cloud0 = _pose([0.4, 0.2, 0.0]), _pose([0.41, 0.2, 0.012])
    X_AcA = np.linalg.inv(X_W_cloud0) @ X_W_body0
    down = np.stack([_pose([0, 0, 0.1 * (1 - s)]) for s in np.linspace(0, 1, H)])
    X_BA = np.stack([down @ (B @ np.linalg.inv(X_AcA)) for B in cases.values()])  # tree cloud frame = W
    ap, params = handle_aperture("mug"), ApertureTermParams()
    moved, snap = aperture_snap(X_BA, tree, np.eye(4), X_AcA, ap, params)
    length, clearance = dict(zip(cases, snap.length)), dict(zip(cases, snap.clearance))
    assert 0.008 <= length["through the hole and the wall"] <= 0.03 and 0.0 < length["on the ring"] <= 0.03
    assert length["past the tip"] == 0.0 and clearance["past the tip"] == -np.inf  # nothing within reach
    # the three that can thread end with the branch's points >= 5.5 mm from the hole's edge (its middle: the
    # hole is 2.3 cm across between the body and the ring, the branch 9 mm thick)
    assert all(clearance[k] >= 0.0055 for k in ("on", "through the hole and the wall", "on the ring"))
    ends = [X_BA_m[-1] @ X_AcA for X_BA_m in moved]
    assert abs(ends[0][0, 3] - ends[1][0, 3]) <= 0.002  # across the hole: the same middle, from either side
    shift = moved[..., :3, 3] - X_BA[..., :3, 3]
    assert np.allclose(moved[..., :3, :3], X_BA[..., :3, :3]) and np.allclose(shift, shift[:, :1])  # rigid
    assert np.allclose(shift[3], 0.0) and np.allclose(shift[:, :, 1], 0.0)  # in the handle's plane (axis y)
    miss = aperture_miss(_assembly(ends, X_W_body0, X_W_cloud0), {"mug": np.zeros((0, 3)), "tree": tree},
                         {"mug": X_W_cloud0, "tree": np.eye(4)}, {"mug": X_W_body0, "tree": np.eye(4)},
                         {"hang": ap}, params)
    assert miss.tolist() == [0.0, 0.0, 0.0, 1.0]
    # snap_radius 0: judged where the prior put it, never moved ("on" passes, the branch nearer the ring)
    off, judged = aperture_snap(X_BA, tree, np.eye(4), X_AcA, ap, ApertureTermParams(snap_radius=0.0))
    assert np.array_equal(off, X_BA) and not judged.length.any()
    assert 0.0 < judged.clearance[0] < clearance["on"] and np.all(judged.clearance[1:] == -np.inf)
    D = snap_shifts(ap, 0.03, 0.004)
    assert np.allclose(D[0], 0.0) and np.all(np.diff(np.linalg.norm(D, axis=1)) >= -1e-12)
    assert np.allclose(D @ np.asarray(ap.axis), 0.0) and np.linalg.norm(D, axis=1).max() <= 0.03 + 1e-9


def test_the_insertion_slides_the_handle_onto_the_branch_from_its_tip_along_the_branch():
    """Γ's way in (aperture_insertion): the hang's last waypoints slide the mug along the branch through its
    handle, from beyond the branch's nearer end, whatever way the prior's path came (here straight down,
    through the branch: the waypoints before the slide then lead from the first straight to its start)."""
    info = object_info("mug")
    q = handle_rest_point(info, 0.0045, (0.0, 1.0, 0.0))
    params = ApertureTermParams()
    L = params.insert_waypoints
    X_AcA = np.eye(4)

    def hang(tree, B_end):
        down = np.stack([_pose([0, 0, 0.1 * (1 - s)]) for s in np.linspace(0, 1, H)])
        X_BA = (down @ B_end)[None]
        return X_BA, *aperture_insertion(X_BA, tree, np.eye(4), X_AcA, handle_aperture("mug"), params)

    # A branch along y from y = -0.1 to 0.1, the handle on it at y = 0.02: its tip 8 cm away, its root 12.
    B_on = _pose([0.6 - q[0], 0.02, 0.3 - q[2]])
    X_BA, moved, (depth,) = hang(_rod(0.6, 0.3), B_on)
    ring = moved[0, :, :3, 3] + np.asarray(info.handle_center)  # the ring's centre (the mug is not turned)
    assert np.allclose(moved[0, 0], X_BA[0, 0]) and np.allclose(moved[0, -1], X_BA[0, -1])
    assert np.allclose(moved[0, H - L:, :3, :3], X_BA[0, -1, :3, :3])  # turned as at the end
    lead = moved[0, :H - L + 1, :3, 3]  # from the first waypoint to the slide's start, in equal steps
    assert np.allclose(np.diff(lead, axis=0), (lead[-1] - lead[0]) / (H - L))
    slide = ring[H - L:] - ring[-1]
    assert np.allclose(slide[:, [0, 2]], 0.0, atol=1e-3)  # along the branch only
    assert np.all(np.diff(slide[:, 1]) < 0) and np.linalg.norm(slide[0]) == pytest.approx(depth, abs=1e-9)
    # from beyond the tip (8 cm of branch + the slab's 1 cm + the 2 cm margin; the points end 1-2 mm short)
    assert 0.105 <= depth <= 0.112

    # A branch 15 deg off the handle's axis: the slide follows the branch, not the axis.
    yaw = np.radians(15.0)
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    hole = np.array([0.6, 0.02, 0.3])
    oblique = (_rod(0.6, 0.3) - hole) @ R.T + hole
    _, moved, (depth,) = hang(oblique, B_on)
    way = moved[0, H - L, :3, 3] - moved[0, -1, :3, 3]
    assert np.degrees(np.arccos(abs(way @ (R @ [0, 1, 0])) / np.linalg.norm(way))) < 3.0

    # A path that comes down beyond the branch's tip, then onto the end from the side (over the branch): kept
    # while it is beyond where the slide starts, then straight from the last such waypoint to that start.
    beyond = [_pose([0.0, 0.15, 0.1 * (1 - s)]) for s in np.linspace(0, 1, 5)]
    side = [_pose([0.1 * (1 - s), 0.0, 0.0]) for s in np.linspace(0, 1, H - 5)]
    X_BA = (np.stack(beyond + side) @ B_on)[None]
    moved, (depth,) = aperture_insertion(X_BA, _rod(0.6, 0.3), np.eye(4), X_AcA, handle_aperture("mug"), params)
    assert np.allclose(moved[0, :5], X_BA[0, :5]) and not np.allclose(moved[0, 5:H - L], X_BA[0, 5:H - L])
    lead = moved[0, 4:H - L + 1, :3, 3]
    assert np.allclose(np.diff(lead, axis=0), (lead[-1] - lead[0]) / (H - L - 4))
    out_along = moved[0, :, 1, 3] - moved[0, -1, 1, 3]  # along the branch, out of the handle (+y: the tip)
    assert np.all(out_along[:H - L + 1] >= depth - 1e-5) and np.all(np.diff(out_along[H - L:]) < 0)

    # A branch running 30 cm on either side: no slide within insert_max, the path as the prior drew it.
    long_rod = _rod(0.6, 0.3, length=0.6, n=12000) + [0.0, -0.2, 0.0]
    X_BA, moved, (depth,) = hang(long_rod, B_on)
    assert np.isnan(depth) and np.array_equal(moved, X_BA)


def test_the_composition_snaps_and_slides_only_a_segment_with_an_aperture_onto_an_unmoved_target():
    """CompositionProblem's Γ segments: the hang (an aperture, a welded tree) is snapped and slid in; the same
    segment without an aperture, or onto a target an earlier segment moved, is the prior's."""
    from h2a_drake.steering.compose import CompositionProblem, InteractionPhase

    info = object_info("mug")
    q = handle_rest_point(info, 0.0045, (0.0, 1.0, 0.0))
    B_near = _pose([0.6 - q[0] + 0.012, 0.02, 0.3 - q[2]])  # 1.2 cm into the mug's wall: a near miss
    down = np.stack([_pose([0, 0, 0.1 * (1 - s)]) for s in np.linspace(0, 1, H)])
    X_BA = (down @ B_near)[None]

    class Prior:  # decodes every x0 to the same hang
        def decode(self, x0):
            return types.SimpleNamespace(poses=X_BA, width=None)

    def segments(phases):
        problem = CompositionProblem(phases, [Prior()] * len(phases), {"mug": np.eye(4), "tree": np.eye(4)},
                                     {"mug": np.eye(4), "tree": np.eye(4)}, np.zeros(7), None, None, None,
                                     object_clouds={"mug": np.zeros((0, 3)), "tree": _rod(0.6, 0.3)})
        return [seg.X_rel for seg in problem.segments([None] * len(phases))[0]]

    ap = handle_aperture("mug")
    (hang,) = segments([InteractionPhase("hang", OBJECT_OBJECT, "mug", "tree", aperture=ap)])
    (plain,) = segments([InteractionPhase("hang", OBJECT_OBJECT, "mug", "tree")])
    _, after_move = segments([InteractionPhase("carry", OBJECT_OBJECT, "tree", "mug"),
                              InteractionPhase("hang", OBJECT_OBJECT, "mug", "tree", aperture=ap)])
    assert np.array_equal(plain, X_BA) and np.array_equal(after_move, X_BA)
    assert 0.008 <= np.linalg.norm(hang[0, -1, :3, 3] - X_BA[0, -1, :3, 3]) <= 0.02  # snapped out of the wall
    slide = hang[0, -ApertureTermParams().insert_waypoints:, :3, 3]
    assert np.allclose(slide[:, [0, 2]], slide[-1, [0, 2]], atol=1e-3) and slide[0, 1] > slide[-1, 1] + 0.08


def test_the_snaps_batched_pass_agrees_with_the_apertures_own_tests():
    """shifted_clearance (float32, shifts batched) passes exactly where Aperture.classify and in_body say the
    aperture term passes, for random branch-like clouds about the handle and random shifts."""
    ap, params = handle_aperture("mug"), ApertureTermParams()
    rng = np.random.default_rng(3)
    centre = np.asarray(ap.center)
    # 40 clouds: a short rod along the handle's axis through a random point near the hole (some in the ring's
    # tube or the body), 60 points each
    P = []
    for _ in range(40):
        p0 = centre + rng.uniform([-0.035, 0.0, -0.035], [0.03, 0.0, 0.035])
        t, a = rng.uniform(-0.03, 0.03, 60), rng.uniform(0, 2 * np.pi, 60)
        P.append(p0 + np.c_[0.0045 * np.cos(a), t, 0.0045 * np.sin(a)])
    P = np.stack(P)
    D = snap_shifts(ap, 0.02, 0.005)
    got = np.isfinite(shifted_clearance(ap, P, D, params))  # (40, G)
    moved = P[:, None] - D[None, :, None]
    inside, rim = ap.classify(moved, params.tolerance)
    want = (inside.sum(-1) >= params.points_for_pass) & ~(rim | ap.in_body(moved, params.tolerance)).any(-1)
    assert 0.05 < want.mean() < 0.95  # both kinds occur
    assert (got == want).mean() >= 0.999  # float32 against float64 at the tests' edges


def test_no_target_points_is_a_miss_and_only_named_segments_count():
    X0 = np.eye(4)
    assembly = _assembly([_pose([0.5, 0.0, 0.2])], X0, X0)
    (miss,) = aperture_miss(assembly, {"tree": np.zeros((0, 3))}, {"mug": X0, "tree": X0}, {"mug": X0},
                            {"hang": handle_aperture("mug")}, ApertureTermParams())
    assert miss == 1.0
    (none,) = aperture_miss(assembly, {"tree": np.zeros((0, 3))}, {"mug": X0, "tree": X0}, {"mug": X0},
                            {"other": handle_aperture("mug")}, ApertureTermParams())
    assert none == 0.0


def test_the_pour_term_costs_a_pour_that_tilts_the_opening_too_little():
    from h2a_drake.steering.compose import PourTermParams, pour_miss

    def tilted(deg):  # the cloud frame turned about x by deg at the segment's end (straight up at its start)
        X = np.eye(4)
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        X[1:3, 1:3] = [[c, -s], [s, c]]
        return X

    ends = [tilted(d) for d in (120.0, 95.0, 85.0, 40.0)]
    X_AE = _pose([0.0, 0.0, 0.12])
    paths = np.stack([np.stack([_pose([0, 0, 0.1]) if h < H - 1 else X for h in range(H)]) for X in ends])
    segments = [types.SimpleNamespace(name="grasp", kind=AGENT_OBJECT, tool="cup", target=None),
                types.SimpleNamespace(name="pour", kind=OBJECT_OBJECT, tool="cup", target="bowl")]
    M = len(ends)
    X_WE = paths @ X_AE
    assembly = types.SimpleNamespace(num_particles=M, segments=segments, X_WE=[X_WE[:, :1].repeat(H, 1), X_WE],
                                     grasps={"cup": np.repeat(X_AE[None], M, axis=0)})
    miss = pour_miss(assembly, {"cup": np.eye(4)}, {"pour": 90.0}, PourTermParams())
    assert miss == pytest.approx([0.0, 0.0, 0.5, 1.0])
    assert np.all(pour_miss(assembly, {"cup": np.eye(4)}, {"other": 90.0}, PourTermParams()) == 0.0)
