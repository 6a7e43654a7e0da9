"""Where the robot really is: the true pose error of ``clmr sil`` runs on the MuJoCo car, with the
pose filter's IMU and without, with a simulated 20 Hz mocap, on a slippery floor; and the model plant.

Each row is one ``clmr sil`` run (its own process, the product's command; ``--no-telemetry``) of
``--duration`` s (25 by default) on the named path, read from its ``--json`` summary and its run
folder:

* ``true x / y``: the tracking RMSE of the plant's true pose against the reference
  (``true_rmse_x``, ``true_rmse_y``: sim/truth.py), what a robot is judged by;
* ``est - true``: the RMS distance between the runtime's pose and the plant's over the run
  (``pose_error_rmse_m``): how well the runtime knows where it is;
* ``heading``: the heading estimate minus the true heading at the end (``heading_drift_deg``);
* ``drive std`` and ``cycle``: the drive force's standard deviation over the armed samples after the
  first 3 s, and whether either channel limit-cycles (the simulator's detector,
  :class:`sim.metrics.ControlMonitor`, over the runtime's logged torques);
* ``end``: the exit code and the trip that ended the run, if any (a ``traction`` trip is exit 5).

The rows (``--rows`` picks some by name): the MuJoCo car at the reference floor's grip with the
IMU off (``[imu] present = false``: odometry only, the baseline) and on; with ``--mocap 20`` (5 mm,
30 ms: sim/mocap.py); at the floor's grip 0.4 (``[device.physics] floor_friction``) and 0.1 (below
the launch's acceleration); the model plant's circle. The issue's aims are printed beside the figures.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from loop import machine_conditions  # noqa: E402  (the loop bench's helper)

from jetson.runtime.configuration.robot_config import load_robot_config  # noqa: E402
from sim.metrics import ControlMonitor  # noqa: E402

IMU_OFF = "[imu]\npresent = false\n"
SLIPPERY = "[device.physics]\nfloor_friction = 0.4\n"
ICE = "[device.physics]\nfloor_friction = 0.1\n"  # grip below the launch's 1 m/s^2
# name: (physics, path, extra args, overlay, aim)
ROWS = {
    "circle odometry": ("mujoco", "circle", [], IMU_OFF, ""),
    "lemniscate odometry": ("mujoco", "lemniscate", [], IMU_OFF, ""),
    "circle imu": ("mujoco", "circle", [], "", "<= 30 mm, heading <= 1 deg"),
    "lemniscate imu": ("mujoco", "lemniscate", [], "", "<= 50 mm, heading <= 1 deg"),
    "circle mocap": ("mujoco", "circle", ["--mocap", "20"], "", "<= 5 mm"),
    "lemniscate mocap": ("mujoco", "lemniscate", ["--mocap", "20"], "", "<= 5 mm"),
    "circle@1.2 mocap": ("mujoco", "circle", ["--mocap", "20", "--speed", "1.2"], "", "<= 5 mm"),
    "lemniscate mu0.4": ("mujoco", "lemniscate", [], SLIPPERY,
                         "no limit cycle; <= 100 mm or a traction trip"),
    "lemniscate mu0.1": ("mujoco", "lemniscate", [], ICE, "(beyond the issue: grip under the launch's)"),
    "circle model": ("model", "circle", [], "", "<= 5 mm"),
}
SETTLE_S = 3.0  # the drive's std and the limit cycle after the start from rest


def control_figures(cycles: Path) -> tuple[float, bool]:
    """(drive force std over the armed samples after SETTLE_S, either channel limit-cycling)."""
    with cycles.open() as fh:
        rows = [r for r in csv.DictReader(fh) if r["armed"] == "1"]
    seen, drive, torques = None, [], []
    for r in rows:
        if r["fb_seq"] == seen or r["torque_drive"] in ("", "nan"):
            continue
        seen = r["fb_seq"]
        if float(r["t_ref"]) < SETTLE_S:
            continue
        td, ts = float(r["torque_drive"]), float(r["torque_steer"])
        drive.append(td)
        torques.append((td, ts))
    if not torques:
        return math.nan, False
    cfg = load_robot_config(None)
    lim = cfg.gains.limits
    mon = ControlMonitor(1.0 / cfg.runtime.loop.rate_hz, (lim.torque_drive_max, lim.torque_steer_max), 1,
                         True)
    for td, ts in torques:
        mon.sample_torques(td, ts)
    return float(np.std(drive)), bool(mon.result(False)["limit_cycle"])


def run(name: str, duration: float) -> dict:
    physics, path, extra, overlay, aim = ROWS[name]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "jetson.cli", "sil", "--physics", physics, "--trajectory", path,
               "--duration", str(duration), "--json", "--no-plots", "--quiet", "--no-telemetry",
               "--out", str(out), *extra]
        if overlay:
            (Path(tmp) / "o.toml").write_text(overlay)
            cmd += ["--config", str(Path(tmp) / "o.toml")]
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=duration * 6 + 120)
        lines = p.stdout.strip().splitlines()
        s = json.loads(lines[-1]) if lines else {}
        log = out / "cycles.csv"
        std, cycle = control_figures(log) if log.exists() else (math.nan, False)
    pf = s.get("pose_filter") or {}
    return {"row": name, "aim": aim, "exit": p.returncode, "ended_by": s.get("ended_by", ""),
            "true_rmse_x": s.get("true_rmse_x"), "true_rmse_y": s.get("true_rmse_y"),
            "pose_error_rmse_m": s.get("pose_error_rmse_m"), "heading_drift_deg": s.get("heading_drift_deg"),
            "drive_std_n": std, "limit_cycle": cycle, "fixes": pf.get("fixes_accepted"),
            "wheelspins": (s.get("traction") or {}).get("wheelspins"),
            "note": "" if lines else p.stderr.strip().splitlines()[-1:]}


def _mm(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v * 1e3:.1f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=25.0)
    ap.add_argument("--rows", default=",".join(ROWS), help="comma-separated row names (default: all)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    names = [n.strip() for n in args.rows.split(",") if n.strip()]
    unknown = [n for n in names if n not in ROWS]
    if unknown:
        ap.error(f"unknown rows {unknown}; known: {', '.join(ROWS)}")
    before = machine_conditions()
    results = [run(n, args.duration) for n in names]
    print(f"machine: before {before}; after {machine_conditions()}; {args.duration:g} s per run")
    if args.json:
        for r in results:
            print(json.dumps(r))
        return 0
    print(f"{'row':<20} {'true x':>7} {'true y':>7} {'est-true':>8} {'heading':>8} {'drive std':>9} "
          f"{'cycle':>5} {'fixes':>5}  end            aim")
    for r in results:
        h = r["heading_drift_deg"]
        end = f"exit {r['exit']}" + (f" {r['ended_by']}" if r["ended_by"] else "")
        print(f"{r['row']:<20} {_mm(r['true_rmse_x']):>7} {_mm(r['true_rmse_y']):>7} "
              f"{_mm(r['pose_error_rmse_m']):>8} {'-' if h is None else f'{h:+.2f}':>8} "
              f"{r['drive_std_n']:>7.2f} N {str(r['limit_cycle']):>5} {r['fixes'] or 0:>5}  {end:<14} "
              f"{r['aim']}"
              f"{' ' + str(r['note']) if r['note'] else ''}")
    print("mm: true x / y = tracking RMSE of the true pose; est-true = RMS of the estimate's distance to "
          "the truth; heading = estimate - truth at the end (deg)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
