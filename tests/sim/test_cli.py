"""``clmr sim`` and ``clmr paper`` end to end, through the installed command table."""

import json
import subprocess
import sys

import pytest

from jetson.cli import main as clmr
from sim import paper
from sim.metrics import KEYS


def run_json(capsys, *argv):
    rc = clmr(["sim", *argv, "--json"])
    out = capsys.readouterr().out
    assert rc == 0
    return json.loads(out)


@pytest.mark.timeout(60)
def test_sim_json_single(capsys):
    out = run_json(
        capsys,
        "--controller",
        "anftsmc",
        "--trajectory",
        "lemniscate",
        "--mode",
        "tracking",
        "--scenario",
        "disturbed",
        "--disturbance-channels",
        "both",
        "--rate",
        "200",
        "--dt",
        "0.001",
        "--duration",
        "2",
        "--seed",
        "7",
    )
    assert set(KEYS) <= set(out)
    assert out["config"]["controller"] == "anftsmc" and out["config"]["rate_hz"] == 200.0
    assert out["diverged"] is False and out["rmse_x"] > 0.0


@pytest.mark.timeout(60)
def test_sim_json_seeds(capsys):
    out = run_json(capsys, "--scenario", "disturbed", "--duration", "1", "--seeds", "4", "--seed", "10")
    assert set(KEYS) <= set(out)
    assert out["seeds"] == [10, 11, 12, 13]
    for key in KEYS:
        assert len(out["per_seed"][key]) == 4
    assert sorted(out["per_seed"]["rmse_v"])[1] <= out["rmse_v"] <= sorted(out["per_seed"]["rmse_v"])[2]


@pytest.mark.timeout(60)
def test_sim_never_converged_is_null(capsys):
    out = run_json(capsys, "--duration", "0.02")
    assert out["convergence_time"] is None


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "argv", [["--rate", "300"], ["--rate", "fast"], ["--dt", "-1"], ["--seeds", "0"], ["--duration", "nan"]]
)
def test_sim_bad_arguments_exit_2_with_message(capsys, argv):
    assert clmr(["sim", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("clmr sim:")


@pytest.mark.timeout(60)
def test_sim_config_file_and_plot(tmp_path, capsys):
    cfg = tmp_path / "run.toml"
    cfg.write_text('[scenario]\ncontroller = "smc"\nduration = 1.0\n[gains]\nk1 = 8.0\n')
    rc = clmr(["sim", "--config", str(cfg), "--plot", str(tmp_path / "fig")])
    assert rc == 0
    assert "smc" in capsys.readouterr().out
    pngs = sorted(p.name for p in (tmp_path / "fig").glob("*.png"))
    assert len(pngs) == 5 and all((tmp_path / "fig" / p).stat().st_size > 5000 for p in pngs)
    bad = tmp_path / "bad.toml"
    bad.write_text("[gains]\nk1 = -8.0\n")
    assert clmr(["sim", "--config", str(bad)]) == 2


@pytest.mark.timeout(180)
def test_paper_report_tables_figures(tmp_path):
    """The real ``clmr paper`` (shorter runs): report, tables, CSV and all figures are written."""
    out = tmp_path / "paper"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "jetson.cli",
            "paper",
            "--out",
            str(out),
            "--duration",
            "2",
            "--no-step-check",
        ],
        capture_output=True,
        text=True,
        timeout=170,
    )
    assert proc.returncode == 0, proc.stderr
    tables = json.loads((out / "tables.json").read_text())
    assert set(tables["ideal"]["ours"]) == set(paper.CONTROLLERS)
    assert tables["ideal"]["paper"]["adaptive-nftsmc"]["rmse_v"] == 0.01
    report = (out / "report.md").read_text()
    assert "Table 4" in report and "Table 5" in report and "Deviations" in report
    for n in list(range(6, 12)) + list(range(12, 19)):
        assert list((out / "figures").glob(f"fig{n}_*.png")), n
    assert len(list((out / "csv").glob("*.csv"))) == 9
    header = (out / "csv" / "ideal_smc.csv").read_text().splitlines()[0]
    assert header.startswith("t,x,y,theta")


@pytest.mark.timeout(60)
def test_sim_waypoint_path(capsys):
    out = run_json(
        capsys,
        "--trajectory",
        "waypoints",
        "--waypoints",
        "0,0;3,0;3,3;0,3",
        "--mode",
        "tracking",
        "--duration",
        "12",
    )
    assert out["config"]["waypoints"] == [[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]]
    assert out["rmse_x"] < 0.005 and out["rmse_y"] < 0.005


@pytest.mark.parametrize(
    "argv",
    [
        ["--trajectory", "waypoints"],
        ["--waypoints", "0,0;1,0;0,0", "--trajectory", "waypoints"],
        ["--waypoints", "0,0;a"],
        ["--config", "missing.toml"],
    ],
)
def test_sim_bad_path_or_config_exit_2(capsys, argv):
    assert clmr(["sim", *argv]) == 2
    assert capsys.readouterr().err.startswith("clmr sim:")


def test_tracking_wheelbase_is_the_robots(tmp_path, capsys):
    bad = tmp_path / "t.toml"
    bad.write_text('[scenario]\nmode = "tracking"\n[scenario.tracking]\nL = 0.3\n')
    assert clmr(["sim", "--config", str(bad)]) == 2
    assert "set it once" in capsys.readouterr().err
