"""Simulator speed: one 25 s scenario (1 ms RK4, controller per stage) and a 256-seed batch, against
the same closed loop integrated by ``scipy.integrate.solve_ivp`` in the same process.

    python bench/sim_speed.py [--repeats 3] [--seeds 256] [--duration 25]

Prints the machine's load, medians of wall time (and CPU time) and the ratios. Aims: <= 0.4 s
per scenario, <= 10 s for 256 seeds. The solve_ivp baseline calls the same controller and model
functions, so it gets faster with them: compare our figures across versions on the same machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from jetson.control import make_controller  # noqa: E402
from jetson.dynamics import ModelConstants, state_derivative  # noqa: E402
from jetson.reference import make_trajectory  # noqa: E402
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=256)
    ap.add_argument("--duration", type=float, default=25.0)
    args = ap.parse_args()
    cfg = ScenarioConfig(duration=args.duration)

    w_one, c_one, res = timed(lambda: simulate(cfg), args.repeats)
    w_zoh, c_zoh, _ = timed(lambda: simulate(dataclasses.replace(cfg, rate_hz=100.0)), args.repeats)
    w_ivp, c_ivp, sol = timed(lambda: solve_ivp_run(cfg), max(1, args.repeats // 2))
    dcfg = dataclasses.replace(cfg, scenario="disturbed")
    w_batch, c_batch, bres = timed(lambda: simulate(dcfg, seeds=range(args.seeds)), 1)
    w_seq, c_seq, _ = timed(lambda: [simulate(dataclasses.replace(dcfg, seed=s)) for s in range(4)], 1)
    per_seq = w_seq / 4

    from bench.loop import machine_conditions  # one definition of the load report

    print(f"machine: {machine_conditions()}")
    print(f"scenario: {cfg.controller}, {cfg.trajectory}, paper mode, {args.duration:g} s, dt {cfg.dt:g} s")
    print(f"  RK4, controller per stage (continuous): median wall {w_one:.3f} s (cpu {c_one:.3f} s)"
          f" over {args.repeats}   [aim <= 0.4 s]")
    print(f"  RK4, controller at 100 Hz (ZOH):        median wall {w_zoh:.3f} s (cpu {c_zoh:.3f} s)")
    print(f"  solve_ivp RK45 (max step dt):           median wall {w_ivp:.3f} s (cpu {c_ivp:.3f} s), "
          f"{sol.nfev} rhs calls")
    print(f"  ratio solve_ivp / ours (continuous):    {w_ivp / w_one:.2f}x wall, {c_ivp / c_one:.2f}x cpu")
    print(f"  check: rmse_v ours {res.metrics['rmse_v']:.5f}")
    print(f"batch: {args.seeds} seeds, disturbed, vectorised over runs")
    print(f"  wall {w_batch:.2f} s (cpu {c_batch:.2f} s) = {w_batch / args.seeds * 1e3:.1f} ms per run   "
          f"[aim <= 10 s]")
    print(f"  sequential single runs: {per_seq:.3f} s per run -> ratio sequential / batch "
          f"{per_seq * args.seeds / w_batch:.2f}x; solve_ivp x {args.seeds} / batch "
          f"{w_ivp * args.seeds / w_batch:.1f}x")
    print(f"  median rmse_v over seeds {statistics.median(bres.metrics['rmse_v']):.5f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
