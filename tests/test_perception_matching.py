"""Perception's matching of clusters to task objects (numpy only, no simulator): objects that touch are split.

The clouds are the objects' own catalogue surface samples (project-generated, as perception's models are), posed on
a table at z = 0, so the test is about the segmentation and the assignment, not about rendering."""

from __future__ import annotations

import numpy as np

from h2a_drake.assets.objects import object_info, sample_points
from h2a_drake.planning.perception import ObjectModel, PerceptionParams, cluster, match_objects, \
    split_merged_clusters


def _placed(model: str, x: float, y: float, n: int = 4000, seed: int = 1) -> np.ndarray:
    return sample_points(model, n, seed=seed) + [x, y, 0.0]


def _box_beside_bowl(gap: float) -> tuple[np.ndarray, dict]:
    """A deep bowl, the cookie box ``gap`` from its rim, a plate, and a kettle no model describes (context)."""
    bowl, box = object_info("bowl_deep"), object_info("cookie_box")
    x_box = 0.40 + bowl.aabb_max[0] - box.aabb_min[0] + gap
    parts = {"bowl": _placed("bowl_deep", 0.40, 0.20), "cookie_box": _placed("cookie_box", x_box, 0.20),
             "plate": _placed("plate", 0.50, -0.20), "kettle": _placed("kettle", 0.78, -0.36)}
    return np.vstack(list(parts.values())), parts


MODELS = [ObjectModel.from_catalogue("plate", "plate"), ObjectModel.from_catalogue("bowl", "bowl_deep"),
          ObjectModel.from_catalogue("cookie_box", "cookie_box")]


def test_a_cookie_box_touching_the_bowl_is_split_off_and_each_object_gets_its_own_points():
    params = PerceptionParams()
    P, parts = _box_beside_bowl(gap=0.008)
    clusters = cluster(P, params.cluster_voxel, params.min_cluster_points)
    # On the 1 cm grid the bowl and the box are one cluster, and the size match then gives the bowl the kettle.
    assert len(clusters) == 3
    unsplit = match_objects(P, clusters, MODELS, 0.0, params)
    assert np.linalg.norm(unsplit["bowl"].points.mean(axis=0)[:2] - parts["kettle"].mean(axis=0)[:2]) < 0.02
    split = split_merged_clusters(P, clusters, MODELS, 0.0, params)
    assert len(split) == 4
    found = match_objects(P, split, MODELS, 0.0, params)
    for name in ("bowl", "cookie_box", "plate"):
        got, truth = found[name].points, parts[name]
        assert abs(len(got) - len(truth)) <= 0.02 * len(truth), name
        assert np.linalg.norm(got.mean(axis=0) - truth.mean(axis=0)) < 0.003, name
        assert found[name].cost < params.split_cost


def test_well_separated_or_well_matched_clusters_are_left_as_they_are():
    params = PerceptionParams()
    P, _ = _box_beside_bowl(gap=0.05)
    clusters = cluster(P, params.cluster_voxel, params.min_cluster_points)
    assert len(clusters) == 4
    assert split_merged_clusters(P, clusters, MODELS, 0.0, params) is clusters
    # A mug tree (thin branches that a finer grid could cut off) matched to its own model is never split.
    tree = _placed("mug_tree_3", 0.6, 0.0, n=3000)
    models = [ObjectModel.from_catalogue("mug_tree", "mug_tree_3")]
    clusters = cluster(tree, params.cluster_voxel, params.min_cluster_points)
    assert split_merged_clusters(tree, clusters, models, 0.0, params) is clusters
    # No finer grid: nothing is split.
    P, _ = _box_beside_bowl(gap=0.008)
    clusters = cluster(P, params.cluster_voxel, params.min_cluster_points)
    assert split_merged_clusters(P, clusters, MODELS, 0.0, PerceptionParams(split_voxels=())) is clusters
