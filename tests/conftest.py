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


@pytest.fixture
def memq_only(monkeypatch):
    """Fails the test if it opens an LCM on anything but ``memq://`` (in process): no test may send to a
    multicast or non-loopback address."""
    import pydrake.lcm

    real = pydrake.lcm.DrakeLcm

    def guarded(*args, **kwargs):
        url = args[0] if args else kwargs.get("lcm_url", "")
        if not (isinstance(url, str) and url.startswith("memq://")):
            raise AssertionError(f"a test opened a non-memq LCM: {url!r}")
        return real(*args, **kwargs)

    monkeypatch.setattr(pydrake.lcm, "DrakeLcm", guarded)
