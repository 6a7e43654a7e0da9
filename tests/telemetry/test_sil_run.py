"""A real SIL run (runtime -> SIL device -> Serial1 pty -> forwarder -> local database), checked
through firebase-admin against the runtime's own cycle log: every telemetry sample the runtime
sent is in the database, in order, with the values the runtime logged (the duties to the percent
the telemetry carries)."""

from __future__ import annotations

import csv
import math

import firebase_admin
import pytest
from firebase_admin import db as fdb
from telemetry_frames import f32

from protocol.database import sample_key
from tests.support.waiting import wait_for

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(90)]


def test_a_sil_run_arrives_complete_in_order_and_as_logged(tmp_path):
    from jetson.runtime.configuration.robot_config import load_robot_config, merge_tables
    from jetson.runtime.control_loop.runner import Runtime
    from sim.sil import ROBOT_ID, TelemetryStack, launch, sil_overrides

    cfg = load_robot_config(overrides=merge_tables(sil_overrides(20), {}))
    dev = launch(cfg, log=lambda m: None)
    tel = TelemetryStack(dev.telemetry_port)
    app = firebase_admin.initialize_app(options={"databaseURL": tel.db_url + "/?ns=clmr"}, name="sil-run")
    try:
        runtime = Runtime(cfg, dev.port, tmp_path, log=lambda m: None, arm=True)
        every = runtime.rates.telemetry_every
        summary = runtime.run(3.0)
        robot = fdb.reference(f"/robots/{ROBOT_ID}", app=app)
        with (tmp_path / "cycles.csv").open() as fh:
            cycles = list(csv.DictReader(fh))
        # the cycles whose telemetry the runtime sent: every `every`-th, once the MCU state is known
        sent = [k for k, row in enumerate(cycles) if k % every == 0 and row["x"] not in ("", "nan")]

        def accounted():                  # every frame sent: decoded by the forwarder or refused by the Mega
            decoded = ((robot.child("forwarder").get() or {}).get("decoder") or {}).get("frames", 0)
            return decoded + dev.snapshot()["relay_dropped"] >= 2 * len(sent)

        wait_for(accounted, 10, lambda: "every frame decoded or dropped "
                 f"(forwarder: {robot.child('forwarder').get()}, device: {dev.snapshot()})")
        runs = robot.child("runs").get(shallow=True)
        assert len(runs) == 1
        samples = robot.child(f"runs/{next(iter(runs))}/samples").order_by_key().get()
        forwarder = robot.child("forwarder").get()
        relay_dropped = dev.snapshot()["relay_dropped"]   # frames the Mega's Serial1 ring refused
    finally:
        firebase_admin.delete_app(app)
        counters = tel.stop()
        dev.stop()
    assert summary["armed_cycles"] > 100 and len(sent) > 50, (summary["armed_cycles"], len(sent), every)
    indices = [v["i"] for v in samples.values()]
    if relay_dropped == 0:
        assert indices == sent, (len(indices), len(sent))        # complete and in order
    else:                                                        # a stalled device dropped some, counted
        assert indices == sorted(indices) and set(indices) <= set(sent)
        assert len(sent) - len(indices) <= relay_dropped
    assert list(samples) == [sample_key(i) for i in indices]
    for rec in samples.values():                                  # as the runtime logged them
        if "x" not in rec or "e_v" not in rec:
            continue                                              # a half the device dropped
        row = cycles[rec["i"]]
        for key in ("x", "y", "theta", "v", "delta", "e_v", "torque_drive", "k1_v", "eps_hat"):
            logged = float(row[key])
            if math.isfinite(logged):
                assert rec[key] == pytest.approx(f32(logged), rel=1e-6, abs=1e-9), (rec["i"], key)
        assert rec["t"] == pytest.approx(float(row["t"]), abs=1e-3)
        assert rec["armed"] == bool(int(float(row["status"])) & 1)
        for key in ("duty_drive", "duty_steer"):                  # the Command's, in whole percent
            units = round(float(row[key]) * 1e4)                  # (1e-4 of full scale, half away from 0)
            percent = math.copysign(math.floor(abs(units) / 100 + 0.5), units)
            assert rec[key] == pytest.approx(percent / 100, abs=1e-9), (rec["i"], key)
    driven = [rec["duty_drive"] for rec in samples.values() if "duty_drive" in rec]
    assert any(d != 0 for d in driven) and all(-1 <= d <= 1 for d in driven)
    assert forwarder["dropped"] == 0 and counters["dropped"] == 0 and counters["decoder"]["crc_errors"] == 0
