"""Benchmark of the telemetry path: frames on a pty -> forwarder (host mode) -> local database.

    python bench/telemetry.py            # throughput and latency, medians of repeated runs
    python bench/telemetry.py --quick    # fewer repeats
    python bench/telemetry.py --requests # only the database's request figures

Prints:
- sustained samples/s with the forwarder's batching (one PATCH per batch) and, as the baseline
  measured in the same process, with one PATCH per sample (batch_max = 1); their ratio;
- the same with the database persisting to a file (journal) against memory only;
- frame-to-database latency (p50, p99): time from writing a sample's last frame on the pty to
  the database announcing it on a Server-Sent-Events stream, at 50 Hz and 100 Hz, for the
  default batch period (150 ms) and a short one (30 ms);
- the database alone: a small GET on a kept-alive loopback connection (p50, p99), requests/s
  from 8 threads (kept-alive GETs, and a GET/PATCH mix), and the cost of each journal fsync mode
  on a small PUT; with the machine's load average beside them.
"""

from __future__ import annotations

import argparse
import contextlib
import http.client
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests" / "telemetry"))
sys.path.insert(0, str(REPO / "esp32"))

from telemetry_frames import Pty, frames, in_process, wait_for  # noqa: E402

from sim.rtdb import start  # noqa: E402

ROBOT = "clmr-01"


def throughput(n: int, batch_max: int, data_file: Path | None) -> float:
    """Samples/s from the first frame written to the last sample acknowledged by the database."""
    blob = b"".join(frames(i) for i in range(n))
    with start(data=data_file) as db:
        pty = Pty()
        fwd = in_process(pty, db.url, db.device_token(ROBOT), capacity=n + 10, batch_max=batch_max,
                         batch_period_ms=10)
        try:
            t0 = time.perf_counter()
            writer = threading.Thread(target=pty.write, args=(blob,))
            writer.start()
            if not wait_for(lambda: fwd.stats()["sent"] == n, 300, period_s=0.002):
                raise RuntimeError(f"not all sent: {fwd.stats()}")
            elapsed = time.perf_counter() - t0
            writer.join()
        finally:
            fwd.stop(drain_ms=0)
            pty.close()
    return n / elapsed


class SampleWatcher:
    """Raw SSE client on /robots/{robot}: the arrival time of every sample key."""

    def __init__(self, db):
        self.seen: dict[int, float] = {}
        self.conn = http.client.HTTPConnection(urlsplit(db.url).hostname, db.port, timeout=30)
        self.conn.request("GET", f"/robots/{ROBOT}.json?auth={db.reader_token}",
                          headers={"Accept": "text/event-stream"})
        self.resp = self.conn.getresponse()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        event = None
        try:
            while True:
                line = self.resp.fp.readline()
                if not line:
                    return
                now = time.perf_counter()
                line = line.decode().rstrip("\n")
                if line.startswith("event: "):
                    event = line[7:]
                elif line.startswith("data: ") and event in ("put", "patch"):
                    msg = json.loads(line[6:])
                    data = msg["data"] if isinstance(msg["data"], dict) else {}
                    for path in data:
                        parts = path.split("/")
                        if len(parts) == 4 and parts[2] == "samples":
                            self.seen.setdefault(int(parts[3]), now)
        except (OSError, ValueError):
            return

    def close(self) -> None:
        self.conn.close()


def latency(rate_hz: float, seconds: float, batch_period_ms: int) -> list[float]:
    """Frame-to-database latencies (ms) of every sample of a real-time stream."""
    n = int(rate_hz * seconds)
    with start() as db:
        watcher = SampleWatcher(db)
        pty = Pty()
        fwd = in_process(pty, db.url, db.device_token(ROBOT), batch_period_ms=batch_period_ms, capacity=10000)
        written: dict[int, float] = {}
        try:
            t0 = time.perf_counter()
            for i in range(n):
                delay = t0 + i / rate_hz - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                pty.write(frames(i))
                written[i] = time.perf_counter()
            wait_for(lambda: len(watcher.seen) >= n, 10, period_s=0.01)
        finally:
            fwd.stop(drain_ms=0)
            pty.close()
            watcher.close()
    return [(watcher.seen[i] - written[i]) * 1000 for i in range(n) if i in watcher.seen]


def _timed(conn: http.client.HTTPConnection, method: str, path: str, body: bytes | None = None) -> float:
    t0 = time.perf_counter()
    conn.request(method, path, body=body)
    resp = conn.getresponse()
    resp.read()
    if resp.status >= 300:
        raise RuntimeError(f"{method} {path}: HTTP {resp.status}")
    return time.perf_counter() - t0


@contextlib.contextmanager
def served(*args: str):
    """``clmr rtdb`` as its own process (as deployed; the clients here do not share its
    interpreter): yields ``(port, device token, reader token, cpu)``; ``cpu()`` is the CPU time
    (s) the server process has used so far."""
    with tempfile.TemporaryDirectory() as tmp:
        names = Path(tmp) / "tokens.json"
        proc = subprocess.Popen([sys.executable, "-m", "jetson.cli", "rtdb", "--port", "0", "--quiet",
                                 "--tokens-out", str(names), *args], cwd=REPO, stdout=subprocess.PIPE,
                                text=True)
        try:
            port = int(re.search(r"127\.0\.0\.1:(\d+)", proc.stdout.readline()).group(1))
            tokens = json.loads(names.read_text())
            yield port, tokens[f"device:{ROBOT}"], tokens["reader"], lambda: _cpu_s(proc.pid)
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=20)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def small_get_ms(n: int) -> list[float]:
    """Latencies (ms) of ``n`` GETs of a small object on one kept-alive connection."""
    with served() as (port, dev, reader, _):
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        _timed(conn, "PUT", f"/robots/{ROBOT}/status.json?auth={dev}", b'{"seq":1,"v":12.5}')
        out = [_timed(conn, "GET", f"/robots/{ROBOT}/status.json?auth={reader}") * 1000 for _ in range(n)]
        conn.close()
    return out


def requests_per_s(threads: int, seconds: float, mix: bool) -> tuple[float, float]:
    """Requests/s answered from ``threads`` kept-alive clients (GETs, or GETs and PATCHes), and
    the server's CPU time per request (us), which the machine's load does not change much."""
    with served() as (port, dev, reader, cpu):
        done, counts = threading.Event(), []

        def client(k: int) -> None:
            conn, n = http.client.HTTPConnection("127.0.0.1", port, timeout=10), 0
            while not done.is_set():
                if mix and n % 2:
                    _timed(conn, "PATCH", f"/robots/{ROBOT}.json?auth={dev}&print=silent",
                           json.dumps({f"status/t{k}": n}).encode())
                else:
                    _timed(conn, "GET", f"/robots/{ROBOT}/status.json?auth={reader}")
                n += 1
            counts.append(n)
            conn.close()

        pool = [threading.Thread(target=client, args=(k,)) for k in range(threads)]
        t0, c0 = time.perf_counter(), cpu()
        for t in pool:
            t.start()
        time.sleep(seconds)
        done.set()
        for t in pool:
            t.join()
        total = sum(counts)
        return total / (time.perf_counter() - t0), (cpu() - c0) / total * 1e6


def put_ms(mode: str, n: int, data_file: Path) -> float:
    """Median latency (ms) of a small PUT with the journal's ``fsync`` mode."""
    with served("--data", str(data_file), "--fsync", mode) as (port, dev, _, _cpu):
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        out = [_timed(conn, "PUT", f"/robots/{ROBOT}/status.json?auth={dev}&print=silent",
                      f'{{"seq":{i}}}'.encode()) * 1000 for i in range(n)]
        conn.close()
    return statistics.median(out)


def request_figures(repeats: int) -> None:
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"database requests on loopback (load average {load}; {os.cpu_count()} cores), "
          f"medians of {repeats} runs")
    lat = [x for _ in range(repeats) for x in small_get_ms(1000)]
    print(f"  small GET, kept-alive connection          : p50 {pct(lat, 50):6.2f} ms   "
          f"p99 {pct(lat, 99):6.2f} ms")
    for name, mix in (("kept-alive GETs", False), ("GET/PATCH mix", True)):
        runs = [requests_per_s(8, 2.0, mix) for _ in range(repeats)]
        rate, us = statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs)
        print(f"  {'8 threads, ' + name:42s}: {rate:9.0f} requests/s   "
              f"(server CPU {us:5.0f} us/request = {1e6 / us:5.0f} requests/s per core)")
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("never", "batch", "always"):
            cost = statistics.median(put_ms(mode, 300, Path(tmp) / f"{mode}{r}.jsonl")
                                     for r in range(repeats))
            print(f"  small PUT, journal fsync={mode:6s}          : p50 {cost:6.2f} ms")


def pct(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q / 100 * (len(values) - 1))))]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="one repeat, shorter streams")
    p.add_argument("--requests", action="store_true", help="only the database's request figures")
    args = p.parse_args()
    repeats = 1 if args.quick else 3
    n = 2000 if args.quick else 5000
    request_figures(repeats)
    if args.requests:
        return 0

    print(f"throughput: {n} samples written at once on the pty, medians of {repeats} runs")
    batched, single, journaled = [], [], []
    throughput(500, 25, None)                         # warm-up (imports, first connections)
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(repeats):
            batched.append(throughput(n, 25, None))
            single.append(throughput(max(500, n // 5), 1, None))
            journaled.append(throughput(n, 25, Path(tmp) / f"db{r}.jsonl"))
    b, s, j = (statistics.median(x) for x in (batched, single, journaled))
    print(f"  forwarder, batch_max 25, memory database : {b:9.0f} samples/s")
    print(f"  baseline, one PATCH per sample (batch 1)  : {s:9.0f} samples/s   "
          f"(batched / baseline = {b / s:.1f}x)")
    print(f"  forwarder, batch_max 25, journal on disk  : {j:9.0f} samples/s   "
          f"(journal / memory = {j / b:.2f})")

    seconds = 3.0 if args.quick else 6.0
    print(f"latency: frame written -> sample announced by the database (SSE), {seconds:g} s streams")
    for period in (150, 30):
        for rate in (50.0, 100.0):
            lat = []
            for _ in range(repeats):
                lat.extend(latency(rate, seconds, period))
            print(f"  batch_period {period:3d} ms, {rate:5.0f} Hz : p50 {pct(lat, 50):6.1f} ms   "
                  f"p99 {pct(lat, 99):6.1f} ms   max {max(lat):6.1f} ms   ({len(lat)} samples)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
