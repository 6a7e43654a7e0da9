"""Without numba (the robot, a wheel with no extras) or with it switched off (``CLMR_NUMBA=0``), the
kernels are plain Python, the simulator runs its Python loop, and the results are the compiled path's;
the controllers import no numba unless ``CLMR_NUMBA_CONTROLLER=1``, which gives them the compiled
update (the same numbers)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from sim.engine import simulate
from sim.scenario import ScenarioConfig
from tests.support.repo_paths import REPO

RUN = """
import json, sys
{block}
from jetson.control import kernels
from sim import engine
from sim.engine import simulate
from sim.scenario import ScenarioConfig
m = simulate(ScenarioConfig(duration=1.0, scenario="disturbed", mode="tracking")).metrics
print(json.dumps({{"compiled": kernels.COMPILED, "kernel": engine.KERNEL is not None,
                   "numba": "numba" in sys.modules and sys.modules["numba"] is not None, "metrics": m}}))
"""


@pytest.mark.timeout(120)
@pytest.mark.parametrize("how", ["numba absent", "CLMR_NUMBA=0"])
def test_the_interpreted_path_runs_and_gives_the_compiled_paths_numbers(how):
    block = "sys.modules['numba'] = None  # import numba fails, as where it is not installed" \
        if how == "numba absent" else ""
    env = {**os.environ, "CLMR_NUMBA": "0" if how == "CLMR_NUMBA=0" else "1"}
    out = subprocess.run([sys.executable, "-c", RUN.format(block=block)], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=100)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    assert not got["compiled"] and not got["kernel"] and not got["numba"]
    here = simulate(ScenarioConfig(duration=1.0, scenario="disturbed", mode="tracking")).metrics
    assert got["metrics"] == json.loads(json.dumps(here))


CONTROLLER = """
import json, sys
from jetson.control import make_controller
c = make_controller("anftsmc")
out = [list(c.update(0.01 * i, 0.6, 0.1, 0.05, 0.5, 0.2, 0.0, 0.0)) for i in range(50)]
print(json.dumps({"numba": "numba" in sys.modules, "module": c.kernel.__module__, "out": out}))
"""


@pytest.mark.timeout(120)
def test_the_controller_imports_numba_only_when_asked_and_gives_the_same_numbers():
    runs = {}
    for flag in ("0", "1"):
        env = {**os.environ, "CLMR_NUMBA_CONTROLLER": flag}
        out = subprocess.run([sys.executable, "-c", CONTROLLER], cwd=REPO, env=env, capture_output=True,
                             text=True, timeout=100)
        assert out.returncode == 0, out.stderr
        runs[flag] = json.loads(out.stdout)
    assert not runs["0"]["numba"] and runs["0"]["module"] == "jetson.control.kernels_interpreted"
    from jetson.control import kernels

    if kernels.COMPILED:
        assert runs["1"]["numba"] and runs["1"]["module"] == "jetson.control.kernels"
    assert runs["0"]["out"] == runs["1"]["out"]
