"""Benchmark of the telemetry path: frames on a pty -> forwarder (host mode) -> local database.

    python bench/telemetry.py            # throughput and latency, medians of repeated runs
    python bench/telemetry.py --quick    # fewer repeats

Prints:
- sustained samples/s with the forwarder's batching (one PATCH per batch) and, as the baseline
  measured in the same process, with one PATCH per sample (batch_max = 1); their ratio;
- the same with the database persisting to a file (journal) against memory only;
- frame-to-database latency (p50, p99): time from writing a sample's last frame on the pty to
  the database announcing it on a Server-Sent-Events stream, at 50 Hz and 100 Hz, for the
  default batch period (150 ms) and a short one (30 ms).
"""

from __future__ import annotations

import argparse
import http.client
import json
import statistics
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


def pct(values: list[float], q: float) -> float:
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q / 100 * (len(values) - 1))))]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="one repeat, shorter streams")
    args = p.parse_args()
    repeats = 1 if args.quick else 3
    n = 2000 if args.quick else 5000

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
