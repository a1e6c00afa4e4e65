"""The tool–target overlap term of S (steering.compose.tool_target_overlap).

Regression: HangMugTree S1 seed 0 (session 4) chose a hang whose handle swept through the branch by 9 mm on
its way on (the robot's clearance term leaves tool and target out), and the mug was knocked out of the hand.
"""

import types

import numpy as np

from h2a_drake.planning.assembly import AGENT_OBJECT, OBJECT_OBJECT
from h2a_drake.steering.compose import OverlapTermParams, tool_target_overlap

H = 16


def _ring(radius=0.03, tube=0.005, n=4000) -> np.ndarray:
    """A handle: a torus in the x–z plane (its hole along y), centred at the origin."""
    rng = np.random.default_rng(0)
    a, b = rng.uniform(0, 2 * np.pi, (2, n))
    r = radius + tube * np.cos(b)
    return np.c_[r * np.cos(a), tube * np.sin(b), r * np.sin(a)]


def _rod(radius=0.006, length=0.12, n=3000) -> np.ndarray:
    """A branch along y from y = 0, radius 6 mm."""
    rng = np.random.default_rng(1)
    a, y = rng.uniform(0, 2 * np.pi, n), rng.uniform(0, length, n)
    return np.c_[radius * np.cos(a), y, radius * np.sin(a)]


def _pose(p) -> np.ndarray:
    X = np.eye(4)
    X[:3, 3] = p
    return X


def _assembly(paths_WA: list, X_AE: np.ndarray, target_moves: np.ndarray | None = None):
    """An assembly with an agent–object segment on the ring and the ring's object–object segment onto the
    rod along the given tool paths (M lists of H positions of the ring's cloud frame)."""
    M = len(paths_WA)
    X_WA = np.stack([np.stack([_pose(p) for p in path]) for path in paths_WA])  # (M,H,4,4)
    X_WE = X_WA @ X_AE
    grasp = np.repeat(X_WE[:, :1], H, axis=1)
    segments = [types.SimpleNamespace(kind=AGENT_OBJECT, tool="ring", target=None),
                types.SimpleNamespace(kind=OBJECT_OBJECT, tool="ring", target="rod")]
    return types.SimpleNamespace(num_particles=M, segments=segments, X_WE=[grasp, X_WE],
                                 grasps={"ring": np.repeat(X_AE[None], M, axis=0)})


def test_a_handle_threaded_onto_a_branch_does_not_overlap_but_one_swept_through_it_does():
    ring_W0 = np.array([0.5, 0.3, 0.2])  # where the ring was observed (its cloud frame's origin)
    clouds = {"ring": _ring() + ring_W0, "rod": _rod()}
    X_W_cloud = {"ring": _pose(ring_W0), "rod": np.eye(4)}
    X_AE = _pose([0.0, 0.0, 0.05])
    s = np.linspace(0.0, 1.0, H)[:, None]
    # Along the branch's axis from beyond its tip onto it: the rod passes through the hole.
    threaded = np.c_[np.zeros(H), 0.20 - 0.14 * s[:, 0], np.zeros(H)]
    # Sideways across the branch at 6 cm along it: the ring's tube sweeps through the rod.
    swept = np.c_[-0.08 + 0.16 * s[:, 0], np.full(H, 0.06), np.full(H, 0.03)]
    # Threaded, but the last two waypoints drop the handle onto the branch (it is meant to rest on it).
    settles = threaded.copy()
    settles[-2:, 2] = 0.03 - 0.005 - 0.006
    assembly = _assembly([threaded, swept, settles], X_AE)
    m_threaded, m_swept, m_settles = tool_target_overlap(assembly, clouds, X_W_cloud, OverlapTermParams())
    assert m_threaded == 0.0
    assert m_swept > 0.1, "the tube crosses the rod at several waypoints"
    assert m_settles == 0.0
    # Judged on the settling waypoints too, the rest on the branch counts.
    (m_strict,) = tool_target_overlap(_assembly([settles], X_AE), clouds, X_W_cloud,
                                      OverlapTermParams(settle_waypoints=0))
    assert m_strict > 0.0


def test_overlap_follows_a_target_moved_by_an_earlier_segment():
    # PrepareTable-like: the rod is first carried 0.3 m along x, then the ring goes where the rod *was*.
    clouds = {"ring": _ring(), "rod": _rod()}
    X_W_cloud = {"ring": np.eye(4), "rod": np.eye(4)}
    X_AE = np.eye(4)
    through_old_place = np.c_[np.linspace(-0.08, 0.08, H), np.full(H, 0.06), np.full(H, 0.03)]
    ring_path = np.stack([np.stack([_pose(p) for p in through_old_place])])
    rod_path = np.stack([np.stack([_pose([0.3 * t, 0.0, 0.0]) for t in np.linspace(0, 1, H)])])
    seg = types.SimpleNamespace
    segments = [seg(kind=AGENT_OBJECT, tool="rod", target=None), seg(kind=OBJECT_OBJECT, tool="rod", target="x"),
                seg(kind=AGENT_OBJECT, tool="ring", target=None), seg(kind=OBJECT_OBJECT, tool="ring", target="rod")]
    eye = np.eye(4)[None, None].repeat(H, axis=1)
    assembly = types.SimpleNamespace(num_particles=1, segments=segments, X_WE=[eye, rod_path, eye, ring_path],
                                     grasps={"rod": np.eye(4)[None], "ring": np.eye(4)[None]})
    (moved,) = tool_target_overlap(assembly, {"ring": clouds["ring"], "rod": clouds["rod"]}, X_W_cloud,
                                   OverlapTermParams())
    assert moved == 0.0, "the rod is no longer there"
    # Had the rod stayed (no earlier segment), the same ring path runs into it.
    stay = types.SimpleNamespace(num_particles=1, segments=segments[2:], X_WE=[eye, ring_path],
                                 grasps={"ring": np.eye(4)[None]})
    (stayed,) = tool_target_overlap(stay, {"ring": clouds["ring"], "rod": clouds["rod"]}, X_W_cloud,
                                    OverlapTermParams())
    assert stayed > 0.1


def test_the_settling_tail_is_where_the_tool_stays_near_its_final_pose():
    from h2a_drake.planning.assembly import settling_tail, settling_tails, tool_cloud_motion

    ring_W0 = np.array([0.5, 0.3, 0.2])
    clouds = {"ring": _ring() + ring_W0, "rod": _rod()}
    X_W_cloud = {"ring": _pose(ring_W0), "rod": np.eye(4)}
    X_AE = _pose([0.0, 0.0, 0.05])
    # Slid onto the branch over 10 waypoints, then lowered 1.5 cm over the last 6 onto it (a hang).
    slide = np.c_[np.zeros(10), np.linspace(0.20, 0.085, 10), np.full(10, 0.015)]
    lower = np.c_[np.zeros(6), np.full(6, 0.06), np.linspace(0.012, -0.0, 6)]
    hang = np.vstack([slide, lower])
    assembly = _assembly([hang], X_AE)
    # Near its end for 6 waypoints ...
    assert settling_tail(tool_cloud_motion(assembly, 1, X_W_cloud), clouds["ring"])[0].tolist() == \
        [False] * 10 + [True] * 6
    # ... but it ends 1.9 cm clear of the rod, so it never rests on it: only the last 2 settle (a cup held
    # tilted over a bowl is not meant to touch it either).
    assert settling_tails(assembly, X_W_cloud, clouds)[1][0].tolist() == [False] * 14 + [True] * 2
    # Lowered onto the rod, it ends on it and settles over the lowering. The contact there is the intended
    # rest: the overlap term leaves it out with the tail, and counts it with the last two waypoints only.
    lowered_onto = hang.copy()
    lowered_onto[10:, 2] = np.linspace(-0.010, -0.022, 6)  # the ring's top tube comes down onto the rod
    a = _assembly([lowered_onto], X_AE)
    tails = settling_tails(a, X_W_cloud, clouds)
    assert tails[1][0].tolist() == [False] * 10 + [True] * 6
    assert tool_target_overlap(a, clouds, X_W_cloud, OverlapTermParams(), tails)[0] == 0.0
    assert tool_target_overlap(a, clouds, X_W_cloud, OverlapTermParams())[0] > 0.0
    # A tool that turns at the end (a cup tilted to pour) moves its corners by more than 2 cm: only the
    # last settle_waypoints count as settling.
    T = tool_cloud_motion(assembly, 1, X_W_cloud).copy()
    for h, ang in zip(range(10, 16), np.linspace(0.0, 1.5, 6)):
        c, s_ = np.cos(ang), np.sin(ang)
        T[0, h, :3, :3] = np.array([[c, 0, s_], [0, 1, 0], [-s_, 0, c]])
    tail = settling_tail(T, clouds["ring"], min_waypoints=2)[0]
    assert tail.tolist() == [False] * 14 + [True] * 2
