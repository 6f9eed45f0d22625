import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def endpoint():
    from imrisk.schemas.testing import loopback_endpoint
    return loopback_endpoint()


@pytest.fixture(scope="session")
def python_exe():
    return sys.executable
