"""The forwarder's core logic on the real MicroPython interpreter and on CPython: same scenario,
same requests, and the properties that matter (nothing lost but what is counted, order, backoff)."""

from __future__ import annotations

import json

import pytest
from telemetry_frames import FORWARDER_DIR, expected, frames

from protocol.database import sample_key
from tests.mpy_runner import run_micropython

pytestmark = [pytest.mark.telemetry, pytest.mark.timeout(120)]

MODULES = ["clmr_protocol", "db_layout", "telemetry_sample", "backlog", "forwarder", "fwd_config"]
RUN1, RUN2 = 120, 30


def stream() -> bytes:
    return b"".join(frames(i) for i in range(RUN1)) + b"".join(frames(i) for i in range(RUN2))


def cpython_result() -> dict:
    import forwarder_scenario  # beside this file (pytest puts this folder on sys.path)

    return json.loads(json.dumps(forwarder_scenario.run(stream(), len(frames(0)))))


@pytest.fixture(scope="module")
def results():
    modules = {name: FORWARDER_DIR / f"{name}.py" for name in MODULES}
    modules["forwarder_scenario"] = FORWARDER_DIR.parent / "tests" / "telemetry" / "forwarder_scenario.py"
    script = ("import json, forwarder_scenario\n"
              "data = open('/data/stream.bin', 'rb').read()\n"
              f"print(json.dumps(forwarder_scenario.run(data, {len(frames(0))})))\n")
    out = run_micropython(script, modules=modules, files={"/data/stream.bin": stream()})
    return json.loads(out), cpython_result()


def test_micropython_and_cpython_send_the_same_requests(results):
    mpy, cpy = results
    assert mpy["stats"] == cpy["stats"]
    assert mpy["attempts"] == cpy["attempts"]
    assert len(mpy["requests"]) == len(cpy["requests"])
    for a, b in zip(mpy["requests"], cpy["requests"], strict=True):
        assert a == b


def test_nothing_is_lost_that_is_not_counted_and_order_is_kept(results):
    _, res = results
    stats = res["stats"]
    sent = []
    runs_meta = []
    for method, url, body in res["requests"]:
        assert method == "PATCH" and url == "https://example-rtdb.test/robots/clmr-01.json"
        for path, value in body.items():
            parts = path.split("/")
            if parts[0] == "runs" and parts[2] == "samples":
                assert parts[3] == sample_key(value["i"])
                sent.append((parts[1], value["i"]))
            elif parts[0] == "runs" and parts[2] == "meta":
                runs_meta.append(parts[1])
        assert body["forwarder"]["sent"] == len(sent)          # the counter travels with the samples
    assert len(sent) == len(set(sent))                          # no duplicate
    assert stats["dropped"] > 0 and stats["backlog"] == 0
    assert len(sent) + stats["dropped"] == RUN1 + RUN2 == stats["accepted"]
    assert res["requests"][-1][2]["forwarder"]["dropped"] == stats["dropped"]
    assert len(runs_meta) == 2 and runs_meta[0] < runs_meta[1]
    first = [i for r, i in sent if r == runs_meta[0]]
    second = [i for r, i in sent if r == runs_meta[1]]
    assert first == sorted(first) and second == list(range(RUN2))
    assert first[:10] == list(range(10))                         # before the outage: complete


def test_backoff_doubles_up_to_its_cap_and_resets(results):
    _, res = results
    attempts = res["attempts"]
    fails = [t for t, ok in attempts if not ok]
    gaps = [b - a for a, b in zip(fails, fails[1:], strict=False)]
    assert gaps[:4] == [100, 200, 400, 800] and all(g == 800 for g in gaps[4:])
    after = [t for t, ok in attempts if ok and t > fails[-1]]
    assert after and after[1] - after[0] <= 100                  # backlog drained at once, no wait


def test_surprises_in_the_adapters_cost_a_pass_never_the_loop_or_a_sample():
    import fwd_config
    import hw_host
    from forwarder import Forwarder, StaticToken, Uplink
    from fwd_loop import Loop
    class FlakyUart:
        def __init__(self):
            self.calls = 0

        def read(self):
            self.calls += 1
            if self.calls == 1:
                raise TypeError("driver bug")           # not an OSError: must not kill the reader
            return frames(self.calls - 2) if self.calls <= 11 else b""

    class FlakyHttp:
        def __init__(self):
            self.calls, self.bodies = 0, []

        def request(self, method, url, body, timeout_s):
            self.calls += 1
            if self.calls <= 2:
                raise KeyError("surprise")              # neither OSError nor a status
            self.bodies.append(json.loads(body))
            return 204, b""

    cfg = fwd_config.check({"database_url": "http://127.0.0.1:1", "auth": {"token": "t"},
                            "batch_period_ms": 10, "backoff_min_ms": 10, "backoff_max_ms": 20})
    http = FlakyHttp()
    clock = hw_host.Clock()
    fwd = Forwarder(cfg, Uplink(http, cfg["database_url"], cfg["robot"], StaticToken("t"), 1.0), clock)
    loop = Loop(fwd, FlakyUart(), hw_host)
    for _ in range(400):                                 # inline reading (no thread): step() reads too
        loop.step()
        if fwd.stats()["sent"] == 10:
            break
        clock.sleep_ms(2)
    assert fwd.stats()["sent"] == 10 and fwd.stats()["failures"] == 2 and loop.errors == 1
    got = sorted(k for b in http.bodies for k in b if "/samples/" in k)
    assert [int(k.rsplit("/", 1)[1]) for k in got] == list(range(10))
    statuses = [b["status"] for b in http.bodies if "status" in b]       # sent when the latest changed
    assert statuses[-1]["i"] == 9 and statuses[-1]["x"] == pytest.approx(expected(9)["x"], rel=1e-7)
