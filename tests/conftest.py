import os
import platform
import sys
from pathlib import Path

# Same numbers on every host. On an AVX-512 x86-64, numpy 2.x takes its own vector
# exp/log/log1p, which differ in the last bit from the C library's for ~5 % of arguments. The
# suite's streams are drawn through numpy (producers/reallike.py: sigma = np.exp(...)), and
# river's logsumexp is numpy's. So the recorded bits (tests/golden_predictions.json) and the
# model-vs-river comparisons held only on hosts without AVX-512. Off here, numpy computes
# what it computes on every other x86-64 host. This must be set before numpy is first
# imported, and it reaches the processes the tests start. imrisk's own fold does not depend
# on it: RiskModel's logsumexp is the C library's (consumers/core/model.py).
if platform.machine().lower() in ("x86_64", "amd64") and "NPY_DISABLE_CPU_FEATURES" not in os.environ:
    if "numpy" in sys.modules:
        raise RuntimeError("tests/conftest.py: numpy was imported before the suite could turn its AVX-512 "
                           "paths off; run the suite with NPY_DISABLE_CPU_FEATURES=X86_V4")
    os.environ["NPY_DISABLE_CPU_FEATURES"] = "X86_V4"  # numpy 2.4's name for the AVX-512 group

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Fixtures that mean "this test opens a real zenoh endpoint or starts a process".
INTEGRATION_FIXTURES = {"endpoint", "python_exe", "certs", "make_pki"}


#: The unit layer's marker expression (docs/architecture.md, "Tests").
UNIT_LAYER = "not slow and not integration"


@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config):
    """The unit layer runs on both cores: ``pytest -m "not slow and not integration"`` is
    given pytest-xdist's ``-n 2`` unless ``-n`` is set, xdist is disabled, or
    IMRISK_TEST_SERIAL=1. Only there: that layer is pure code and files, safe to split;
    the whole suite (CI) and the integration tests stay serial, since they start
    processes whose waits are bounded for one test at a time on 2 cores."""
    if hasattr(config, "workerinput") or os.environ.get("IMRISK_TEST_SERIAL") == "1":
        return None
    if " ".join((config.option.markexpr or "").split()) != UNIT_LAYER or config.option.collectonly:
        return None
    if getattr(config.option, "numprocesses", "absent") is None:  # xdist present, no -n given
        config.option.numprocesses = 2
    return None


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
