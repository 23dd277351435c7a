"""The benchmark: its cost on hand-made stops with known terms, its set frozen by version, and
a run of it as a user types it (a plug-in beside the baselines; a plug-in that fails)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from xml.etree import ElementTree

import pytest
import xmlschema

from abs_hil.analysis import conclusions
from abs_hil.tools import benchmark as b

ROOT = Path(__file__).resolve().parents[1]
PID = f"{ROOT / 'examples' / 'controllers' / 'pid_slip.py'}:PidSlip"

#: The set's digest at SET_VERSION 1: a change of the set (its specs or a shipped scenario)
#: must come with a new version, so that results of different sets are never compared.
SET_V1 = "e93809280eafa5a1"


def stop(**over) -> dict:
    row = {
        "bd_m": 70.0,
        "bd_ratio": 1.05,
        "lock_above_15kmh_s": 0.3,
        "heading_deviation_deg": 3.0,
        "iaca_nm": 2.0e6,
        "stop_time_s": 4.0,
        "reached_exit": True,
    }
    return row | over


def test_a_stops_cost_is_each_term_as_documented() -> None:
    cost = b.stop_cost(stop(), {"bd_m": 60.0})
    assert cost["distance"] == pytest.approx(5.0)  # 5 % over the bound
    assert cost["vs_locked"] == pytest.approx(2 * 100 * (70 / 60 - 1))  # weight 2
    assert cost["lock"] == pytest.approx(20 * 0.2)  # 0.2 s beyond the first 0.1 s
    assert cost["yaw"] == pytest.approx(2.0)  # beyond 1 deg
    assert cost["chatter"] == pytest.approx(0.1 * 0.5)  # 0.5 MN m/s
    assert cost["not_stopped"] == 0.0
    assert cost["total"] == pytest.approx(sum(v for k, v in cost.items() if k != "total"))


def test_what_a_good_stop_costs_and_what_a_stop_not_reached_costs() -> None:
    good = b.stop_cost(
        stop(bd_m=59.0, bd_ratio=1.0, lock_above_15kmh_s=0.05, heading_deviation_deg=0.5, iaca_nm=0.0), {"bd_m": 60.0}
    )
    assert good["total"] == 0.0  # shorter than locked, at the bound, no lock, straight, smooth
    lost = b.stop_cost(stop(reached_exit=False), {"bd_m": 60.0})
    assert lost["not_stopped"] == 100.0 and lost["vs_locked"] == 200.0


def test_the_sets_score_is_the_mean_of_its_stops_and_the_compliance_penalty() -> None:
    score = b.Score("x", compliance_failed=2, compliance_applicable=30)
    score.stops = [
        {"cost": b.stop_cost(stop(), {"bd_m": 60.0})},
        {"cost": b.stop_cost(stop(bd_ratio=1.15), {"bd_m": 60.0})},
    ]
    terms = score.terms
    assert terms["distance"] == pytest.approx(10.0) and terms["compliance"] == 2 * b.COMPLIANCE_PENALTY
    assert terms["total"] == pytest.approx(sum(v for k, v in terms.items() if k != "total"))


def test_the_set_is_frozen_by_its_version() -> None:
    assert (b.SET_VERSION, b.set_digest()) == (1, SET_V1), "the set changed: raise SET_VERSION and record its digest"
    assert {name: s.total_runs for name, s in b.specs("smc").items()} == {"nominal": 20, "varied": 24, "sensor_lost": 4}
    one, other = b.specs("smc")["varied"], b.specs("rule-based")["varied"]
    assert [one.run(i).values | {"controller": 0} for i in range(24)] == [
        other.run(i).values | {"controller": 0} for i in range(24)
    ]  # every controller meets the same drawn stops


def test_a_conclusion_holds_where_the_observer_is_never_worse_and_fails_where_it_mostly_is() -> None:
    assert conclusions.verdict([0.9, 1.0, 0.5]) == "holds"
    assert conclusions.verdict([0.9, 1.01, 0.5]) == "weakened"
    assert conclusions.verdict([1.1, 1.01, 0.5]) == "fails"
    assert conclusions.verdict([1.1, 0.9]) == "weakened"  # half is not most


def abs_hil(*args: str, timeout: float = 900) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "abs_hil", *args], capture_output=True, text=True, cwd=ROOT, env=env, timeout=timeout
    )


@pytest.mark.slow
def test_a_plugin_is_scored_beside_the_baselines_and_the_page_opens_offline(tmp_path: Path) -> None:
    p = abs_hil(
        "benchmark", "--algo", PID, "--no-compliance", "--workers", "2", "--out", str(tmp_path), "--format", "json"
    )
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout)
    assert out["benchmark"]["set_version"] == 1 and out["benchmark"]["set_digest"] == SET_V1
    assert {r["controller"] for r in out["ranking"]} == {PID, *b.BASELINES}
    data = json.loads((tmp_path / "benchmark.json").read_text())
    for c in data["controllers"]:
        assert len(c["stops"]) == 48 and not c["errors"]
        for s in c["stops"]:  # each stop's total is its terms' sum, and the set's its stops' mean
            assert s["cost"]["total"] == pytest.approx(sum(v for k, v in s["cost"].items() if k != "total"), abs=1e-3)
        mean = sum(s["cost"]["distance"] for s in c["stops"]) / 48
        assert c["terms"]["distance"] == pytest.approx(mean, abs=1e-3)
    page = (tmp_path / "benchmark.html").read_text()
    assert "data:image/png;base64," in page and "<script src" not in page and "pid-slip" in page
    markdown = (tmp_path / "benchmark.md").read_text()
    assert "# abs-hil benchmark v1 (cost v1)" in markdown and "## Do the paper's conclusions survive?" in markdown
    assert set(out["paper_conclusions"]) == {"BD", "ISE", "IACA"}
    assert set(out["paper_conclusions"].values()) <= {"holds", "weakened", "fails"}
    cells = data["paper_conclusions"]["cells"]
    assert len(cells) == 2 * len(conclusions.CONDITIONS)
    for c in cells:  # each ratio is the two stops' KPIs, as recorded
        assert c["ratio_bd_m"] == pytest.approx(c["ndob_bd_m"] / c["smc_bd_m"])


@pytest.mark.slow
def test_a_plugin_that_raises_fails_the_benchmark_with_exit_1(tmp_path: Path) -> None:
    law = tmp_path / "law.py"
    law.write_text(
        "from abs_hil.controllers.smc import SlidingModeNdob\n\n\n"
        "class Late(SlidingModeNdob):\n    name = 'late'\n\n"
        "    def control(self, m, e, caps):\n"
        "        if m.t > 2.0:\n            raise RuntimeError('late bug')\n"
        "        return super().control(m, e, caps)\n"
    )
    junit = tmp_path / "benchmark.xml"
    p = abs_hil(
        "benchmark",
        "--algo",
        f"{law}:Late",
        "--no-compliance",
        "--workers",
        "2",
        "--out",
        str(tmp_path / "o"),
        "--junit",
        str(junit),
    )
    assert p.returncode == 1, p.stderr[-2000:]
    assert "late: " in p.stderr or "Late" in p.stderr
    data = json.loads((tmp_path / "o" / "benchmark.json").read_text())
    late = next(c for c in data["controllers"] if c["label"] == "late")
    assert late["errors"] and "Late.step at t = " in late["errors"][0] and "RuntimeError: late bug" in late["errors"][0]
    xmlschema.XMLSchema(ROOT / "tests" / "data" / "junit.xsd").validate(str(junit))
    cases = {(c.get("classname"), c.get("name")): c for c in ElementTree.parse(junit).iter("testcase")}
    assert cases[("late", "score")].find("failure") is not None and cases[("smc", "score")].find("failure") is None
