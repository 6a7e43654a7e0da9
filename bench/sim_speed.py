"""Simulator speed: one 25 s scenario (1 ms RK4, controller per stage) compiled (numba, the kernels of
jetson/control/kernels.py) against the same law in pure Python in the same process, and a 256-seed
batch; the closed loop integrated by ``scipy.integrate.solve_ivp`` as an outside reference.

    python bench/sim_speed.py [--repeats 5] [--seeds 256] [--duration 25] [--no-cold]

Prints the machine's load, the compile time (a cold compile into an empty cache, in a child process,
and this process's first call, which loads numba's on-disk cache), then medians of wall time (and
CPU time) of the paper run compiled, in the Python loop (what runs without numba) and through the
same kernel source uncompiled, and the ratios. Aims: one paper run <= 0.05 s after compilation and
>= 40x pure Python; <= 10 s for 256 seeds. The solve_ivp baseline calls the Python controller and
model functions, so it gets faster with them: compare our figures across versions on one machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from jetson.control import kernels, make_controller  # noqa: E402
from jetson.dynamics import ModelConstants, state_derivative  # noqa: E402
from jetson.reference import make_trajectory  # noqa: E402
from sim import engine  # noqa: E402
from sim.engine import simulate  # noqa: E402
from sim.scenario import ScenarioConfig  # noqa: E402


def timed(fn, repeats: int):
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return statistics.median(walls), statistics.median(cpus), out


def solve_ivp_run(cfg: ScenarioConfig):
    """The paper-mode closed loop through solve_ivp (RK45, max step = dt, rtol 1e-6): the controller
    is evaluated at every right-hand-side call and commits whenever time moves forward."""
    from scipy.integrate import solve_ivp

    k = ModelConstants.of(cfg.robot)
    ctrl = make_controller(cfg.controller, robot=cfg.robot)
    traj = make_trajectory(cfg.trajectory, L=cfg.robot.L)
    r0 = traj.sample(0.0)
    last = [-1.0]

    def rhs(t, q):
        r = traj.sample(t)
        adv = t > last[0]
        last[0] = max(last[0], t)
        u = ctrl.update(t, q[4], q[5], q[3], r.v, r.omega, r.v_dot, r.omega_dot, adv)
        return state_derivative(k, q[2], q[3], q[4], q[5], u.torque_drive, u.torque_steer)

    y0 = [r0.x, r0.y, r0.theta, r0.delta, cfg.v0, cfg.omega0]
    sol = solve_ivp(rhs, (0.0, cfg.duration), y0, method="RK45", max_step=cfg.dt, rtol=1e-6, atol=1e-9)
    return sol


COLD = """
import os, sys, time
sys.path.insert(0, {root!r})
t0 = time.perf_counter()
from sim.engine import simulate
from sim.scenario import ScenarioConfig
t1 = time.perf_counter()
simulate(ScenarioConfig(duration=0.01))
t2 = time.perf_counter()
simulate(ScenarioConfig(duration=0.01))
print(t1 - t0, t2 - t1 - (time.perf_counter() - t2))
"""


def cold_compile() -> tuple:
    """(import s, first call's compile s) in a child process whose numba cache is empty."""
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        out = subprocess.run([sys.executable, "-c", COLD.format(root=str(ROOT))], env=env, check=True,
                             capture_output=True, text=True)
    imp, comp = (float(x) for x in out.stdout.split())
    return imp, comp


def with_kernel(kernel, fn):
    """``fn()`` with the engine's closed loop set to ``kernel`` (None: the Python loop)."""
    def run():
        saved, engine.KERNEL = engine.KERNEL, kernel
        try:
            return fn()
        finally:
            engine.KERNEL = saved
    return run


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=256)
    ap.add_argument("--duration", type=float, default=25.0)
    ap.add_argument("--no-cold", action="store_true", help="skip the cold compile (a child process)")
    args = ap.parse_args()
    cfg = ScenarioConfig(duration=args.duration)
    from bench.loop import machine_conditions  # one definition of the load report

    print(f"machine: {machine_conditions()}")
    print(f"scenario: {cfg.controller}, {cfg.trajectory}, paper mode, {args.duration:g} s, dt {cfg.dt:g} s")
    if not kernels.COMPILED:
        print("  numba is not installed (pip install -e '.[fast-sim]'): the Python loop only")
    else:
        if not args.no_cold:
            imp, comp = cold_compile()
            print(f"  compile, cold (empty cache, child process): {comp:.2f} s (import {imp:.2f} s)")
        t0 = time.perf_counter()
        simulate(ScenarioConfig(duration=0.01))
        first = time.perf_counter() - t0
        t0 = time.perf_counter()
        simulate(ScenarioConfig(duration=0.01))
        print(f"  first call, numba's on-disk cache: {first - (time.perf_counter() - t0):.3f} s "
              "(apart from the runs below)")

    w_one, c_one, res = timed(lambda: simulate(cfg), args.repeats)
    w_zoh, c_zoh, _ = timed(lambda: simulate(dataclasses.replace(cfg, rate_hz=100.0)), args.repeats)
    how = "compiled" if kernels.COMPILED else "Python loop"
    print(f"  RK4, controller per stage (continuous), {how}: median wall {w_one:.4f} s (cpu {c_one:.4f} s)"
          f" over {args.repeats}   [aim <= 0.05 s]")
    print(f"  RK4, controller at 100 Hz (ZOH), {how}:        median wall {w_zoh:.4f} s (cpu {c_zoh:.4f} s)")
    if kernels.COMPILED:
        py_repeats = max(1, min(3, args.repeats))
        w_py, c_py, res_py = timed(with_kernel(None, lambda: simulate(cfg)), py_repeats)
        w_in, c_in, res_in = timed(with_kernel(kernels.interpreted(), lambda: simulate(cfg)), py_repeats)
        same = res_py.metrics == res.metrics == res_in.metrics
        print(f"  pure Python, the Python loop (no numba):  median wall {w_py:.3f} s (cpu {c_py:.3f} s) over "
              f"{py_repeats} -> compiled is {w_py / w_one:.1f}x wall, {c_py / c_one:.1f}x cpu   [aim >= 40x]")
        print(f"  pure Python, the kernels uncompiled:      median wall {w_in:.3f} s (cpu {c_in:.3f} s) -> "
              f"compiled is {w_in / w_one:.1f}x wall, {c_in / c_one:.1f}x cpu")
        print(f"  metrics identical compiled / Python loop / uncompiled kernels: {'yes' if same else 'NO'}")
    w_ivp, c_ivp, sol = timed(lambda: solve_ivp_run(cfg), 1)
    print(f"  solve_ivp RK45 (max step dt):           median wall {w_ivp:.3f} s (cpu {c_ivp:.3f} s), "
          f"{sol.nfev} rhs calls")
    print(f"  ratio solve_ivp / ours (continuous):    {w_ivp / w_one:.1f}x wall, {c_ivp / c_one:.1f}x cpu")
    print(f"  check: rmse_v ours {res.metrics['rmse_v']:.5f}")
    dcfg = dataclasses.replace(cfg, scenario="disturbed")
    w_batch, c_batch, bres = timed(lambda: simulate(dcfg, seeds=range(args.seeds)), 1)
    w_seq, c_seq, _ = timed(lambda: [simulate(dataclasses.replace(dcfg, seed=s)) for s in range(4)], 1)
    per_seq = w_seq / 4
    way = ("compiled single runs one after the other" if kernels.COMPILED
           else "vectorised over runs (numpy), the controller per RK4 stage")
    print(f"batch: {args.seeds} seeds, disturbed, {way}")
    print(f"  wall {w_batch:.2f} s (cpu {c_batch:.2f} s) = {w_batch / args.seeds * 1e3:.1f} ms per run   "
          f"[aim <= 10 s]")
    print(f"  sequential single runs ({how}): {per_seq:.3f} s per run -> ratio sequential / batch "
          f"{per_seq * args.seeds / w_batch:.2f}x; solve_ivp x {args.seeds} / batch "
          f"{w_ivp * args.seeds / w_batch:.1f}x")
    print(f"  median rmse_v over seeds {statistics.median(bres.metrics['rmse_v']):.5f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
