import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Fixtures that mean "this test opens a real zenoh endpoint or starts a process".
INTEGRATION_FIXTURES = {"endpoint", "python_exe", "certs"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if INTEGRATION_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.integration)


@pytest.fixture
def endpoint():
    from imrisk.schemas.testing import loopback_endpoint
    return loopback_endpoint()


@pytest.fixture(scope="session")
def python_exe():
    return sys.executable
