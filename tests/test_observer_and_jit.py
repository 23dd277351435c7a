"""The observer's bandwidth and its exact discretisation; the compiled physics and control laws
against the same code run as plain Python."""

from __future__ import annotations

import cmath
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from abs_hil.controllers import ControllerConfig, make_controller
from abs_hil.controllers.smc import PARAMS, observer_update

ROOT = Path(__file__).resolve().parents[1]
BANDWIDTH_HZ = 100.0


def pole(period_s: float) -> float:
    """The observer pole the SMC+NDOB controller uses at this control period."""
    return float(make_controller("smc-ndob", ControllerConfig(control_period_s=period_s))._params[PARAMS.observer_pole])


@pytest.mark.parametrize("period_s", [0.0005, 0.001, 0.005])
def test_the_observer_follows_a_disturbance_step_exactly_as_the_continuous_lag(period_s: float) -> None:
    """d_hat/d = L/(s+L): after n periods of a unit step, 1 - exp(-L n Ts), at any period."""
    p, d_hat = pole(period_s), 0.0
    for n in range(1, 200):
        d_hat = observer_update(d_hat, 1.0, 0.0, p)  # slip rate 1, nominal dynamics 0: d = 1
        assert d_hat == pytest.approx(1.0 - math.exp(-2.0 * math.pi * BANDWIDTH_HZ * n * period_s), abs=1e-12)


def gain_at(frequency_hz: float, p: float, period_s: float) -> float:
    """|H(e^{j w Ts})| of d_hat[k+1] = p d_hat[k] + (1 - p) d[k]."""
    z = cmath.exp(1j * 2.0 * math.pi * frequency_hz * period_s)
    return abs((1.0 - p) / (z - p))


@pytest.mark.parametrize("period_s", [0.0005, 0.001])
def test_the_observer_bandwidth_is_100_hz_at_the_control_period(period_s: float) -> None:
    """-3 dB at 100 Hz (within 2 %, the sampling's own share); forward Euler would put it near 157 Hz."""
    assert gain_at(BANDWIDTH_HZ, pole(period_s), period_s) == pytest.approx(1.0 / math.sqrt(2.0), rel=0.02)
    assert gain_at(0.0, pole(period_s), period_s) == pytest.approx(1.0, abs=1e-12)
    euler = 1.0 - 2.0 * math.pi * BANDWIDTH_HZ * period_s
    assert gain_at(BANDWIDTH_HZ, euler, period_s) > 1.05 / math.sqrt(2.0)


STOPS = """
import hashlib, json, numpy as np
from abs_hil.nodes.loop import RunConfig, simulate
from plant_emulator.scenario import load_scenario
out = {}
for name, controller, actuator in (("low_mu", "smc-ndob", "ideal"), ("low_mu", "rule-based", "hydraulic"),
                                   ("low_mu", "smc", "lag"), ("mu_jump_low_high", "smc-ndob", "hydraulic")):
    r = simulate(load_scenario(name), RunConfig(controller=controller, actuator=actuator))
    out[f"{name}/{controller}/{actuator}"] = {
        k: hashlib.sha256(np.ascontiguousarray(v, dtype=float).tobytes()).hexdigest() for k, v in r.series.items()
    }
print(json.dumps(out))
"""


@pytest.mark.slow
def test_compiled_and_plain_python_give_the_same_stops() -> None:
    """A few short stops with numba and with NUMBA_DISABLE_JIT=1 (plain Python), each in its own
    process: every recorded series the same to the bit."""
    runs = []
    for jit_off in ("0", "1"):
        env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_DISABLE_JIT": jit_off}
        p = subprocess.run([sys.executable, "-c", STOPS], capture_output=True, text=True, env=env, timeout=600)
        assert p.returncode == 0, p.stderr
        runs.append(json.loads(p.stdout))
    assert runs[0] == runs[1]


# --- the compiled code's cache ------------------------------------------------------------


def _copy_sources(root: Path) -> None:
    for package in ("abs_hil", "plant_emulator"):
        for path in (ROOT / package).rglob("*.py"):
            target = root / path.relative_to(ROOT)
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(path.read_bytes())


def test_an_edit_in_any_module_gives_the_compiled_code_another_cache(tmp_path: Path) -> None:
    """numba's own cache misses an edit of a function called from another file: the cache is
    per version of all the sources, so the rule-based logic cannot run an old dump_priority."""
    from abs_hil.core.compiled import source_digest

    _copy_sources(tmp_path)
    before = source_digest(tmp_path)
    assert source_digest(tmp_path) == before
    valves = tmp_path / "abs_hil/controllers/valves.py"
    valves.write_text(valves.read_text().replace("ACCUMULATOR_FULL_SHARE = 0.05", "ACCUMULATOR_FULL_SHARE = 0.06"))
    assert source_digest(tmp_path) != before


def test_the_cache_directory_is_the_source_version_s_and_stale_ones_go(tmp_path: Path) -> None:
    """A child process compiles into <cache>/abs-hil/numba/<digest>; another version's
    directory unused for more than a week is removed, a recent one is kept."""
    from abs_hil.core.compiled import STALE_CACHE_S, source_digest

    base = tmp_path / "abs-hil" / "numba"
    old, recent = base / "0000000000000000", base / "1111111111111111"
    for d in (old, recent):
        d.mkdir(parents=True)
    stale = os.stat(old).st_mtime - STALE_CACHE_S - 60
    os.utime(old, (stale, stale))
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(XDG_CACHE_HOME=str(tmp_path), PYTHONPATH=str(ROOT))
    code = "import os, abs_hil.core.compiled, numba; print(os.environ['NUMBA_CACHE_DIR'], numba.config.CACHE_DIR)"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode == 0, p.stderr
    here = str(base / source_digest())
    assert p.stdout.split() == [here, here]
    assert not old.exists() and recent.exists()
