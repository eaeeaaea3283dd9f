import numpy as np
import pytest

from orca_estimator.core.model import SingleTrackModel
from orca_estimator.core.params import EstimatorParams, default_params_path, load_params


@pytest.fixture
def params() -> EstimatorParams:
    return load_params(default_params_path())


@pytest.fixture
def model(params) -> SingleTrackModel:
    return SingleTrackModel(params)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)
