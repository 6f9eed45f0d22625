"""`imrisk eval`: the README's commands run as written, bad files get typed errors naming
the column and row, the events it stores are readable by `report` and `sql`."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.csv as pcsv
import pyarrow.parquet as pq
import pytest

from imrisk.producers.reallike import reallike_stream, write_csv
from imrisk.schemas.vocabulary import SIGMA_NAMES

ROOT = Path(__file__).resolve().parents[1]


def _readme_eval_commands() -> list[str]:
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## The published probability, and your own data", 1)[1].split("\n## ", 1)[0]
    block = re.findall(r"```bash\n(.*?)```", section, re.S)[0]
    return [l for l in block.splitlines() if l.strip()]


def _run(argv, cwd, timeout=120):
    return subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def _cli(*args):
    return [sys.executable, "-m", "imrisk.ops.cli", *args]


@pytest.mark.slow  # two CLI runs over 3000 rows, then report and sql on the store: ~12 s
@pytest.mark.integration
def test_the_readme_eval_commands_run_and_their_claims_hold(tmp_path):
    cmds = _readme_eval_commands()
    assert len(cmds) == 2 and "reallike" in cmds[0] and " eval " in cmds[1]
    for c in cmds:
        argv = shlex.split(c)
        argv[0] = sys.executable if argv[0].endswith("python") else argv[0]
        if argv[0].endswith("imrisk"):
            argv = _cli(*argv[1:])
        out = _run(argv, tmp_path)
        assert out.returncode == 0, out.stderr
    text = out.stdout
    rows = {l.split()[0]: l for l in text.splitlines() if l.split() and l.split()[0] in ("published", "gnb", "base")}

    def brier(m):
        return float(rows[m].split()[5])  # accuracy, [ci], auc, [ci], brier

    def ece(m):
        return float(rows[m].split()[9])
    assert brier("published") < brier("gnb") and brier("published") < brier("base")
    assert ece("published") < ece("gnb")
    # the README's figures are this run's
    readme = (ROOT / "README.md").read_text()
    assert f"published Brier\n({brier('published'):.3f})" in readme or f"published Brier ({brier('published'):.3f})" in readme.replace("\n", " ")
    shares = re.search(r"published probability (\d+), of which ([\d.]+)% failed; raw GNB (\d+), of which ([\d.]+)% failed", text)
    assert shares and float(shares.group(2)) < float(shares.group(4))
    # --store: report and sql work on it
    sql = _run(_cli("sql", "--store", str(tmp_path / "eval-store"), "--format", "json",
                    "SELECT count(*) AS n, count(p_success_gnb) AS g FROM interactions"), tmp_path)
    assert sql.returncode == 0, sql.stderr
    assert '"n": 3000' in sql.stdout.replace("'", '"') or "3000" in sql.stdout
    rep = _run(_cli("report", "--store", str(tmp_path / "eval-store"), "--out", str(tmp_path / "rep")), tmp_path)
    assert rep.returncode == 0, rep.stderr
    assert (tmp_path / "rep" / "report.md").is_file()


@pytest.mark.integration  # starts imrisk processes
def test_json_output_has_every_model_and_interval(tmp_path):
    f = tmp_path / "d.parquet"
    s = reallike_stream(400, 3)
    names = [f"s{k}" for k in range(6)]
    pq.write_table(pa.table({**{n: s.sigma[:, k] for k, n in enumerate(names)}, "ok": s.success.astype(int),
                             "when": list(range(400, 0, -1))}), f)
    out = _run(_cli("eval", "--data", str(f), "--sigma-columns", ",".join(names), "--success-column", "ok",
                    "--order-column", "when", "--bootstrap", "50", "--json"), tmp_path)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["rows"] == 400 and set(r["models"]) == {"published", "gnb", "gnb_log", "lr", "lr_log", "base", "tol"}
    for m in r["models"].values():
        for k in ("accuracy", "auc", "brier", "log_loss", "ece"):
            lo, hi = m[k]["ci95"]
            assert lo <= hi


BAD_FILES = [
    (lambda t: t.set_column(2, "sigma_z_m", pa.array([-0.1] + [0.01] * 9)), "sigma_z_m", "negative_sigma"),
    (lambda t: t.set_column(0, "sigma_x_m", pa.array([0.01] * 4 + [float("nan")] + [0.01] * 5)), "sigma_x_m", "non_finite"),
    (lambda t: t.drop_columns(["sigma_yaw_rad"]), "sigma_yaw_rad", "missing_field"),
    (lambda t: t.set_column(6, "success", pa.array(["yes", "maybe"] + ["no"] * 8)), "success", "wrong_type"),
]


def _bad_file(tmp_path, mutate):
    t = pa.table({**{n: [0.01] * 10 for n in SIGMA_NAMES}, "success": [True, False] * 5})
    f = tmp_path / "bad.csv"
    pcsv.write_csv(mutate(t), f)
    return f


@pytest.mark.parametrize("mutate,field,reason", BAD_FILES)
def test_bad_files_get_a_typed_error_naming_the_column(tmp_path, mutate, field, reason):
    from imrisk.ops.cmd_eval import read_data
    from imrisk.schemas.errors import ImriskError
    with pytest.raises(ImriskError) as exc:
        read_data(_bad_file(tmp_path, mutate))
    assert exc.value.field == field and exc.value.reason == reason and field in str(exc.value)


@pytest.mark.integration  # starts imrisk processes
@pytest.mark.parametrize("mutate,field,reason", BAD_FILES[:1] + BAD_FILES[-1:])
def test_the_cli_exits_2_with_the_typed_error(tmp_path, mutate, field, reason):
    out = _run(_cli("eval", "--data", str(_bad_file(tmp_path, mutate))), tmp_path)
    assert out.returncode == 2, (out.stdout, out.stderr)
    assert field in out.stderr and reason in out.stderr


@pytest.mark.integration  # starts imrisk processes
def test_a_missing_file_is_a_config_error(tmp_path):
    out = _run(_cli("eval", "--data", str(tmp_path / "nope.csv")), tmp_path)
    assert out.returncode == 2 and "--data" in out.stderr


@pytest.mark.integration  # starts imrisk eval
def test_bench_eval_times_the_fold_beside_the_gnb_alone(tmp_path, capsys):
    from imrisk.ops.bench.bench_eval import main as bench_eval
    out = tmp_path / "eval.md"
    assert bench_eval(["--rows", "300", "--quick", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "GNB alone (assess + learn)" in text and "x the 5 s budget" in text and "load average" in text
    assert text.strip() in out.read_text()
