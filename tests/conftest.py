import pytest

from rossgc_mav.core.model import QuadModel, pd_gain_matrix
from rossgc_mav.core.paths import DEFAULT_VEHICLE
from rossgc_mav.core.vehicle import load_vehicle


@pytest.fixture(scope="session")
def vehicle():
    return load_vehicle(DEFAULT_VEHICLE)


@pytest.fixture(scope="session")
def model(vehicle):
    return QuadModel.from_vehicle(vehicle)


@pytest.fixture(scope="session")
def K_pd(vehicle):
    return pd_gain_matrix(vehicle.pd_gains)


def pytest_collection_modifyitems(items):
    """Everything under tests/integration/ (sockets, processes, SITL) is marked ``integration``, so that
    ``pytest -m "not integration"`` is the fast unit run."""
    for item in items:
        if "integration" in item.path.parts:
            item.add_marker(pytest.mark.integration)
