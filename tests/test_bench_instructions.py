"""`bench instructions`: its paths run the code they name, and its count is valgrind's."""

import shutil
import subprocess

import pytest

from imrisk.ops.bench import bench_instructions as bi


@pytest.mark.parametrize("path", bi.PATHS)
def test_each_path_runs_and_predicts_every_interaction(path):
    # the child's own guard: a path that predicted fewer than n would make its count a lie
    bi._child(path, 7, 1)
    bi._child(path, 7, 3)  # payloads of 3 Detections, then their 3 Outcomes


def test_a_path_it_does_not_know_is_refused():
    with pytest.raises(SystemExit, match="unknown path 'fold'"):
        bi._child("fold", 3, 1)


def test_the_count_is_read_from_a_real_cachegrind_report():
    if shutil.which("valgrind") is None:
        pytest.skip("valgrind is not installed here")
    r = subprocess.run(["valgrind", "--tool=cachegrind", "--cache-sim=no", "--cachegrind-out-file=/dev/null", "true"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert bi.instructions(r.stderr) > 10_000  # a dynamically linked /bin/true runs ~100k
    with pytest.raises(ValueError, match="no 'I refs' line"):
        bi.instructions("==1== ERROR SUMMARY: 0 errors")
