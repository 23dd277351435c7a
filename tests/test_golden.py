"""Golden results: a set of short stops whose KPIs and recorded series must stay bit for bit
through refactoring. ``ABS_HIL_WRITE_GOLDEN=1 pytest tests/test_golden.py`` rewrites the file
after a change of behaviour that is meant (say why in the commit)."""

from __future__ import annotations

import hashlib
import json
import os
import threading
from pathlib import Path

import numpy as np
import pytest
from test_bus import service_cfg
from test_envelope import KNOWN

from abs_hil.nodes.loop import RunConfig, RunResult, simulate
from abs_hil.nodes.plant_node import PlantNodeConfig
from abs_hil.tools import envelope as env
from abs_hil.tools.runner import run_in_process
from conftest import scenario

GOLDEN = Path(__file__).with_name("golden.json")
KPI_KEYS = ("bd_m", "bd_ratio", "ise", "ise_per_wheel", "iaca_nm", "stop_time_s", "wheel_lock", "max_lock_s")
KPI_KEYS += ("heading_deviation_deg", "max_yaw_rate_dps", "valve_switches_per_s")
CASES = [
    (name, controller, actuator)
    for name in ("high_mu", "split_mu")
    for controller in ("smc", "smc-ndob", "rule-based", "none")
    for actuator in ("ideal", "lag", "hydraulic")
]


def fingerprint(result: RunResult, locked: RunResult | None) -> dict:
    """The KPIs, a hash of each recorded series' float64 bytes, and the envelope's verdict
    beside the locked-wheel stop of the same scenario and actuator (None for that one)."""
    summary, series = result.summary(), result.series
    hashes = {
        k: hashlib.sha256(np.ascontiguousarray(v, dtype=float).tobytes()).hexdigest()[:16] for k, v in series.items()
    }
    verdict = None if locked is None else env.judge(result.summary(), locked.summary())
    return {"kpis": {k: summary.get(k) for k in KPI_KEYS}, "series": hashes, "verdict": verdict}


def stop(name: str, controller: str, actuator: str) -> RunResult:
    """A golden stop, set up as the envelope sets it up (select-low where the sides differ)."""
    select_low = name in env.SELECT_LOW and controller != "none"
    return simulate(scenario(name), RunConfig(controller=controller, actuator=actuator, select_low_rear=select_low))


def offline(name: str, controller: str, actuator: str) -> dict:
    locked = None if controller == "none" else stop(name, "none", actuator)
    return fingerprint(stop(name, controller, actuator), locked)


def over_the_bus() -> dict:
    """One lockstep stop over the virtual bus (threads), high_mu, SMC+NDOB: its KPIs (the
    nodes do not hand out their series; the quantised offline loop equals them, test_bus)."""
    outcome = run_in_process(scenario("high_mu"), service_cfg("high_mu"), PlantNodeConfig(), threading.Event())
    assert outcome.ok
    return {"kpis": {k: outcome.summary.get(k) for k in KPI_KEYS}}


def current() -> dict:
    runs = {f"{n}/{c}/{a}": offline(n, c, a) for n, c, a in CASES}
    runs["bus/high_mu/smc-ndob/lockstep"] = over_the_bus()
    return runs


@pytest.fixture(scope="module")
def golden() -> dict:
    if os.environ.get("ABS_HIL_WRITE_GOLDEN"):
        GOLDEN.write_text(json.dumps(current(), indent=1, sort_keys=True) + "\n")
    return json.loads(GOLDEN.read_text())


@pytest.mark.parametrize(("name", "controller", "actuator"), CASES)
def test_an_offline_stop_is_bit_for_bit_the_golden_one(name: str, controller: str, actuator: str, golden: dict) -> None:
    assert offline(name, controller, actuator) == golden[f"{name}/{controller}/{actuator}"]


@pytest.mark.parametrize(
    ("name", "controller", "actuator"),
    [
        pytest.param(n, c, a, marks=pytest.mark.xfail(strict=True, reason=KNOWN[(n, c, a, False)]))
        if (n, c, a, False) in KNOWN
        else (n, c, a)
        for n, c, a in CASES
        if c != "none"
    ],
)
def test_a_golden_stop_is_inside_the_envelope(name: str, controller: str, actuator: str, golden: dict) -> None:
    """The recorded verdict, not only the values: a stop recorded anew that breaks the
    envelope fails here all the same."""
    assert golden[f"{name}/{controller}/{actuator}"]["verdict"] == []


def test_a_lockstep_bus_stop_is_the_golden_one(golden: dict) -> None:
    assert over_the_bus() == golden["bus/high_mu/smc-ndob/lockstep"]
