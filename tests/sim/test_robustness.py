"""``clmr robustness``: spec checks, draws, chunking, the report, and serial = distributed bit for bit
against a real two-process Dask LocalCluster."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from jetson.cli import main as clmr
from jetson.config import ConfigError
from sim.robustness import execution
from sim.robustness.sampling import draw
from sim.robustness.spec import load_spec

# Small on purpose: 8 draws of 1.5 s in chunks of 4: two per-batch groups (the control rates), and
# per-run arrays (delay, a plant scale, the battery of the motor models) inside each batch.
SMALL = """
[study]
seed = 11
chunk = 4
worst = 4
[scenario]
mode = "tracking"
scenario = "disturbed"
trajectory = "lemniscate"
rate_hz = 100
duration = 1.5
actuator = "motor"
[vary.rate_hz]
dist = "choice"
values = [50, 100]
[vary.delay_ms]
dist = "uniform"
low = 0.0
high = 15.0
[vary."plant.m_c"]
dist = "log-uniform"
low = 0.8
high = 1.5
[vary.battery_v]
dist = "normal"
mean = 12.0
std = 0.5
low = 11.0
high = 12.6
"""


def write(tmp_path, text: str, name: str = "spec.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.fixture(scope="module")
def cluster():
    from distributed import LocalCluster

    with execution.client(None, 2) as client:
        assert len(client.scheduler_info()["workers"]) == 2
        cl = client.cluster
        assert isinstance(cl, LocalCluster) and cl.processes
        yield client


BAD = [
    ("[vary.rate_hz]\ndist = 'uniform'\nlow = -1.0\nhigh = 10.0\n", "vary.rate_hz.low = -1"),
    ("[vary.rate_hz]\ndist = 'gamma'\n", "vary.rate_hz.dist = 'gamma'"),
    ("[vary.rate_hz]\ndist = 'uniform'\nlow = 1.0\n", "vary.rate_hz: dist = 'uniform' needs high"),
    ("[vary.rate_hz]\ndist = 'uniform'\nlow = 20.0\nhigh = 10.0\n", "vary.rate_hz: low = 20.0 is above high"),
    ("[vary.rate_hz]\ndist = 'uniform'\nlow = 1.0\nhigh = 2.0\nmean = 3\n", "vary.rate_hz.mean"),
    ("[vary.rate_hz]\ndist = 'choice'\nvalues = ['fast']\n", "vary.rate_hz.values"),
    ("[vary.rate_hz]\ndist = 'choice'\nvalues = [50, 1e9]\n", "vary.rate_hz.values = 1000000000.0"),
    ("[vary.rate_hz]\ndist = 'choice'\nvalues = [50]\nweights = [1, 2]\n", "vary.rate_hz.weights"),
    ("[vary.\"robot.m_c\"]\ndist = 'log-uniform'\nlow = 0.0\nhigh = 2.0\n", "vary.robot.m_c.low = 0.0"),
    ("[vary.\"robot.mass\"]\ndist = 'uniform'\nlow = 1.0\nhigh = 2.0\n", "vary.robot.mass: no such"),
    ("[vary.trajectory]\ndist = 'choice'\nvalues = [1]\n", "vary.trajectory: only a numeric"),
    ("[vary.seed]\ndist = 'choice'\nvalues = [1]\n", "vary.seed"),
    ("[study]\nchunk = 0\n[vary.rate_hz]\ndist = 'choice'\nvalues = [50]\n", "study.chunk = 0"),
    ("[stuff]\n[vary.rate_hz]\ndist = 'choice'\nvalues = [50]\n", "unknown table(s) stuff"),
    ("[scenario]\nrate_hz = 100\n", "vary: the spec needs"),
    ("[scenario]\nrate_hz = 100\nmood = 'good'\n[vary.rate_hz]\ndist = 'choice'\nvalues = [50]\n",
     "scenario.mood"),
    ("[vary.rate_hz]\ndist = 'choice'\nvalues = [50, 100\n", "spec.toml"),  # TOML syntax
]


@pytest.mark.parametrize("text,needle", BAD)
def test_bad_spec_is_one_line_exit_2(tmp_path, capsys, text, needle):
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_spec(path)
    assert needle in str(exc.value)
    rc = clmr(["robustness", "--spec", path, "--draws", "4", "--out", str(tmp_path / "out"), "--serial"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("clmr robustness: ") and needle in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv,needle", [
    (["--draws", "0"], "--draws must be >= 1"),
    (["--draws", "2", "--workers", "0"], "--workers must be >= 1"),
    (["--draws", "2", "--scheduler", "not an address::"], "--scheduler 'not an address::': invalid address"),
])
def test_bad_options_are_one_line_exit_2(tmp_path, capsys, argv, needle):
    path = write(tmp_path, "[vary.rate_hz]\ndist = 'choice'\nvalues = [50]\n[scenario]\nduration = 0.1\n")
    rc = clmr(["robustness", "--spec", path, "--out", str(tmp_path / "o"), "--no-progress", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1


def test_a_value_the_engine_refuses_is_a_spec_error_before_any_run(tmp_path, capsys):
    path = write(tmp_path, "[scenario]\nrate_hz = 100\nduration = 1\n"
                 "[vary.rate_hz]\ndist = 'choice'\nvalues = [50, 33]\n")
    rc = clmr(["robustness", "--spec", path, "--draws", "40", "--out", str(tmp_path / "o"), "--serial"])
    err = capsys.readouterr().err
    assert rc == 2 and "vary.rate_hz = 33" in err and "whole number of steps" in err
    assert len(err.strip().splitlines()) == 1


def test_draws_come_from_the_spec_seed_alone(tmp_path):
    text = """
[study]
seed = 5
[vary.rate_hz]
dist = "choice"
values = [25, 50, 100]
[vary."robot.m_c"]
dist = "normal"
mean = 2.3
std = 1.0
low = 1.5
high = 3.0
[vary."robot.L"]
dist = "log-uniform"
low = 0.1
high = 0.4
[vary."disturbance.amplitude"]
dist = "uniform"
low = 0.0
high = 2.0
"""
    spec = load_spec(write(tmp_path, text))
    many, few = draw(spec, 3000), draw(spec, 7)
    # draw i does not depend on how many draws the study has
    assert many.seeds[:7] == few.seeds and all(many.values[k][:7] == few.values[k] for k in few.values)
    other = load_spec(write(tmp_path, text.replace("seed = 5", "seed = 6"), "other.toml"))
    assert draw(other, 7).seeds != few.seeds
    assert len(set(many.seeds)) == many.n
    m_c = np.asarray(many.values["robot.m_c"])
    assert m_c.min() == 1.5 and m_c.max() == 3.0  # clipped normal: both ends reached
    assert abs(np.mean((m_c > 1.5) & (m_c < 3.0)) - 0.546) < 0.03  # P(-0.8 < z < 0.7)
    L = np.log(np.asarray(many.values["robot.L"]))
    assert L.min() >= math.log(0.1) and L.max() <= math.log(0.4)
    assert abs(np.mean(L) - 0.5 * (math.log(0.1) + math.log(0.4))) < 0.03  # uniform in log
    amp = np.asarray(many.values["disturbance.amplitude"])
    assert abs(amp.mean() - 1.0) < 0.04 and amp.min() >= 0.0 and amp.max() <= 2.0
    rates = np.asarray(many.values["rate_hz"])
    assert set(rates) == {25.0, 50.0, 100.0}
    assert all(abs(np.mean(rates == r) - 1 / 3) < 0.04 for r in (25, 50))


def test_the_shipped_spec_loads_and_its_draws_reach_the_engine():
    from tests.support.repo_paths import REPO

    spec = load_spec(str(REPO / "sim" / "robustness" / "specs" / "realistic.toml"))
    assert spec.scenario.actuator == "motor" and spec.scenario.rate_hz == 100.0
    d = draw(spec, 50)
    per_batch = {v.path for v in spec.vary} - set(execution.PER_RUN)
    assert per_batch == {"rate_hz"}  # every other key goes to the engine per run: few, large batches
    plan = execution.chunks(d, spec.study.chunk)
    assert len(plan) == 1 and len(list(execution.batches(spec.scenario, plan[0]))) == 3


def test_per_run_keys_are_the_engines():
    from sim.engine import PER_RUN_KEYS
    from sim.robustness.spec import field_at

    assert sorted(execution.PER_RUN.values()) == sorted(PER_RUN_KEYS)
    for path in execution.PER_RUN:  # each a numeric [scenario] key with a range
        hint, meta = field_at(path)
        assert hint in (float, int) and meta.get("lo") is not None


def test_chunks_and_batches_depend_on_the_spec_only(tmp_path):
    spec = load_spec(write(tmp_path, SMALL))
    d = draw(spec, 8)
    plan = execution.chunks(d, spec.study.chunk)
    assert [c.start for c in plan] == [0, 4] and [len(c.seeds) for c in plan] == [4, 4]
    assert execution.chunks(draw(spec, 10), 4)[2].seeds == draw(spec, 10).seeds[8:]  # the last one shorter
    for chunk in plan:
        seen = []
        for cfg, seeds, per_run, idx in execution.batches(spec.scenario, chunk):
            seen += idx
            assert sorted(per_run) == ["battery_v", "delay_ms", "m_c"]  # the engine's per-run names
            for path, name in (("delay_ms", "delay_ms"), ("plant.m_c", "m_c"), ("battery_v", "battery_v")):
                assert per_run[name].tolist() == [chunk.values[path][i] for i in idx]
            assert {chunk.values["rate_hz"][i] for i in idx} == {cfg.rate_hz}
            assert cfg.delay_ms == spec.scenario.delay_ms  # per-run keys stay the batch's design value
            assert seeds == [chunk.seeds[i] for i in idx]
        assert sorted(seen) == list(range(len(chunk.seeds)))


@pytest.mark.timeout(180)
def test_serial_equals_distributed_bit_for_bit(tmp_path, cluster, capsys):
    spec = load_spec(write(tmp_path, SMALL))
    d = draw(spec, 8)
    plan = execution.chunks(d, spec.study.chunk)
    serial = execution.merge(execution.run_serial(spec.scenario, spec.gains, plan), d.n)
    dist = execution.merge(execution.run_distributed(cluster, spec.scenario, spec.gains, plan), d.n)
    assert serial == dist  # exact float equality, draw by draw, metric by metric
    # a second study on the same client (a first version lost data the first one released)
    again = execution.run_distributed(cluster, spec.scenario, spec.gains, plan[:1])
    assert again[0].metrics == {k: v[:4] for k, v in serial.items()}
    assert not any(serial["diverged"]) and len(set(serial["rmse_x"])) == d.n  # 8 distinct runs
    assert set(d.values["rate_hz"]) == {50.0, 100.0}  # both per-batch groups are in the study
    for i in (0, 5):  # a draw rerun alone through the float path: the same run, to rounding
        alone = execution.run_one(spec.scenario, spec.gains, d, i)
        assert alone["rmse_x"] == pytest.approx(serial["rmse_x"][i], rel=1e-6)
        assert alone["rms_torque_drive"] == pytest.approx(serial["rms_torque_drive"][i], rel=1e-6)

    # the command through the same running scheduler: the same draws and the same numbers
    rc = clmr(["robustness", "--spec", write(tmp_path, SMALL), "--draws", "8", "--out", str(tmp_path / "o"),
               "--json", "--no-progress", "--scheduler", cluster.scheduler.address])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["engine"] == f"Dask scheduler {cluster.scheduler.address}"
    assert out["rmse_x"]["max"] == max(serial["rmse_x"])
    assert out["rmse_x"]["median"] == np.median(serial["rmse_x"])
    with (tmp_path / "o" / "draws.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["seed"]) for r in rows] == list(d.seeds)
    assert [float(r["rmse_x"]) for r in rows] == serial["rmse_x"]  # repr round-trips: the same bits
    assert [float(r["delay_ms"]) for r in rows] == list(d.values["delay_ms"])


REPORT = """
[study]
seed = 3
chunk = 3
worst = 4
[scenario]
mode = "tracking"
trajectory = "lemniscate"
rate_hz = 100
duration = 1
dt = 0.002
[vary.rate_hz]
dist = "choice"
values = [20, 100]
[vary."disturbance.proportional"]
dist = "choice"
values = [0.2, 0.4]
"""


@pytest.mark.timeout(120)
def test_report_folder(tmp_path, capsys):
    rc = clmr(["robustness", "--spec", write(tmp_path, REPORT), "--draws", "6", "--out", str(tmp_path / "r"),
               "--serial", "--json", "--no-progress"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["draws"] == 6 and out["chunk"] == 3 and len(out["worst"]) == 4
    smap = out["stability_map"]
    assert smap["delay_ms"] == ["(fixed)"] and smap["rate_hz"] == ["20", "100"]
    assert sum(sum(r) for r in smap["draws"]) == 6
    worst = out["worst"]
    assert worst[0]["params"]["rate_hz"] == 20.0  # the slow rate tracks worse
    assert [w["rmse_xy"] for w in worst] == sorted((w["rmse_xy"] for w in worst), reverse=True)
    report = (tmp_path / "r" / "report.md").read_text()
    assert "## Worst 4 draws" in report and "| draw | seed | disturbance.proportional | rate_hz |" in report
    for fig in ("rmse", "sensitivity", "stability_map"):
        png = tmp_path / "r" / "figures" / f"{fig}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"figures/{fig}.png" in report
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["worst"] == worst
    sens = out["sensitivity"]
    assert set(sens) == {"rate_hz", "disturbance.proportional"} and sens["rate_hz"] < -0.5  # faster: better
    assert "| `rate_hz` |" in report


def test_rank_correlation_is_spearmans():
    from scipy.stats import spearmanr

    from sim.robustness.summary import spearman

    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.choice([1.0, 2.0, 3.0], 40)  # ties, as a choice key has
        y = rng.normal(size=40) + x
        y[3] = math.inf  # a diverged draw ranks worst
        assert spearman(x, y) == pytest.approx(spearmanr(x, y).statistic, abs=1e-12)
    assert spearman([1.0, 1.0], [1.0, 2.0]) is None
