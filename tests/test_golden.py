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

from abs_hil.nodes.loop import RunConfig, RunResult, simulate
from abs_hil.nodes.plant_node import PlantNodeConfig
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


def fingerprint(result: RunResult) -> dict:
    """The KPIs, and a hash of each recorded series' float64 bytes."""
    summary, series = result.summary(), result.series
    hashes = {
        k: hashlib.sha256(np.ascontiguousarray(v, dtype=float).tobytes()).hexdigest()[:16] for k, v in series.items()
    }
    return {"kpis": {k: summary.get(k) for k in KPI_KEYS}, "series": hashes}


def offline(name: str, controller: str, actuator: str) -> dict:
    r = simulate(scenario(name), RunConfig(controller=controller, actuator=actuator))
    return fingerprint(r)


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


def test_a_lockstep_bus_stop_is_the_golden_one(golden: dict) -> None:
    assert over_the_bus() == golden["bus/high_mu/smc-ndob/lockstep"]
