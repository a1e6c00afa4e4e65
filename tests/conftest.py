"""Shared fixtures. Tests run on 2 cores: keep torch single-threaded and Drake quiet."""

import os

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

from h2a_drake.paths import DIAGRAMS_DIR  # noqa: E402

SCENARIO_FILES = sorted(DIAGRAMS_DIR.glob("*.scenarios.yaml"))


def all_scenarios():
    """(file, name) for every simulation scenario in diagrams/ (hardware_*: tests/test_hardware.py)."""
    from h2a_drake.config import scenario_names

    return [(f, n) for f in SCENARIO_FILES if not f.name.startswith("hardware") for n in scenario_names(f)]


@pytest.fixture(scope="session")
def pour_s1():
    from h2a_drake.config import load_scenario

    return load_scenario(DIAGRAMS_DIR / "pour_in_bowl.scenarios.yaml", "S1")
