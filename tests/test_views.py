"""Meshcat views (h2a_drake.views): particles coloured by score as they denoise, clouds, the planned path."""

from __future__ import annotations

import types

import numpy as np
import pytest
from pydrake.geometry import Meshcat

from h2a_drake.views import ParticleHistory, animate_particles, publish_clouds, publish_particles, publish_plan, \
    score_colours


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


def test_score_colours_run_from_red_to_green():
    c = score_colours(np.array([-3.0, -1.0, -2.0, -np.inf]))
    assert tuple(c[1][:2]) == (0, 255) and tuple(c[0][:2]) == (255, 0)  # best green, worst red
    assert c[0, 0] > c[2, 0] > c[1, 0]
    assert tuple(c[3]) == (128, 128, 128)


def test_particle_steps_are_drawn_and_animated(meshcat):
    hist = ParticleHistory(max_points_per_particle=4)
    rng = np.random.default_rng(0)
    for k in range(3):
        X = np.tile(np.eye(4), (5, 10, 1, 1))
        X[..., :3, 3] = rng.normal(size=(5, 10, 3))
        hist.record(types.SimpleNamespace(X_WE=[X[:, :6], X[:, 6:]]), -rng.random(5))
    assert len(hist.steps) == 3 and hist.steps[0][0].shape == (5, 4, 3)
    paths = publish_particles(meshcat, hist)
    assert paths == [f"/h2a/steering/step_{k:02d}" for k in range(3)] and all(meshcat.HasPath(p) for p in paths)
    publish_clouds(meshcat, rng.normal(size=(100, 3)), {"cup": rng.normal(size=(20, 3))})
    assert meshcat.HasPath("/h2a/clouds/scene") and meshcat.HasPath("/h2a/clouds/cup")
    publish_plan(meshcat, rng.normal(size=(30, 3)))
    assert meshcat.HasPath("/h2a/plan/tcp")
    before = len(meshcat.StaticHtml())
    meshcat.StartRecording()
    animate_particles(meshcat, paths, seconds_per_step=0.1)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    # the replay now carries the visibility key frames (3 frames x 3 paths)
    assert len(meshcat.StaticHtml()) > before
