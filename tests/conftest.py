import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Fixtures that mean "this test opens a real zenoh endpoint or starts a process".
INTEGRATION_FIXTURES = {"endpoint", "python_exe", "certs", "make_pki"}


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


@pytest.fixture(scope="session")
def make_pki(tmp_path_factory):
    """``make_pki(routers, identities) -> dir``: a CA and certificates from ops/make_certs.sh
    (the script a deployment uses), for the given router and identity names."""
    import subprocess

    def make(routers: str, identities: str) -> Path:
        d = tmp_path_factory.mktemp("pki")
        subprocess.run(["bash", str(ROOT / "ops" / "make_certs.sh"), str(d)], check=True, capture_output=True,
                       timeout=180, env={"PATH": "/usr/bin:/bin", "ROUTERS": routers, "IDENTITIES": identities})
        return d
    return make
