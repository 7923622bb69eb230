"""Fixtures of the design tests."""

from __future__ import annotations

import os

import pytest

from design_paper import DESIGN_BIN, SCEN


@pytest.fixture(scope="session")
def scenarios():
    from scenario import load_scenario

    return {k: load_scenario(SCEN / f"paper_{k}.toml") for k in "abc"} | {
        "homogeneous": load_scenario(SCEN / "homogeneous.toml")}


@pytest.fixture(scope="session")
def design_bin():
    assert DESIGN_BIN.exists(), f"{DESIGN_BIN} missing: install the package into .venv"
    return str(DESIGN_BIN)


@pytest.fixture
def env():
    e = dict(os.environ)
    e.pop("PYTHONPATH", None)
    return e
