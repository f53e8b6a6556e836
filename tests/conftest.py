"""Shared fixtures. Heavy objects are built once per session."""

from __future__ import annotations

import numpy as np
import pytest

from quadsim.params import load_model, params_from_model
from quadsim.quad import Quad


@pytest.fixture(scope="session")
def mj_model():
    return load_model()


@pytest.fixture(scope="session")
def params(mj_model):
    return params_from_model(mj_model)


@pytest.fixture(scope="session")
def quad(mj_model) -> Quad:
    return Quad(mj_model)


@pytest.fixture(scope="session")
def rigid_quad(mj_model) -> Quad:
    return Quad(mj_model, kinematics="rigid")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20191219)
