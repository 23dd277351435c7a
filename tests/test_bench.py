"""``abs-hil bench --quick`` runs on a fresh machine and reports every section. Figures are
checked for sense (positive, consistent), never against a time: the machines are noisy."""

from __future__ import annotations

import json
import subprocess
import sys

from netns import ROOT, needs_netns


@needs_netns
def test_bench_quick_reports_every_section_with_its_ratio() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "abs_hil", "bench", "--quick", "--format", "json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    r = json.loads(p.stdout)
    assert r["machine"]["cpus"] >= 1 and r["quick"]
    for row in r["offline"]:
        assert row["x_real_time"] > 0 and row["ratio_to_target"] == round(row["x_real_time"] / 50.0, 2)
    assert {row["actuator"] for row in r["offline"]} == {"ideal", "lag", "hydraulic"}
    sweep = r["sweep"]
    assert "error" not in sweep, sweep
    assert sweep["stops"] == 16 and sweep["stops_per_s_plain_loop"] > 0 and sweep["stops_per_s_sweep_2_workers"] > 0
    assert sweep["speedup_2_workers"] > 0 and sweep["cluster_start_s"] > 0
    assert r["codec"]["rejected"] == 0 and r["codec"]["decode_check_frames_per_s"] > 0
    assert r["decode_log"]["frames"] == 100_000 and r["decode_log"]["peak_rss_mb"] > 0
    for name in ("loop_1khz", "loop_1khz_fifo", "loop_2khz_fifo"):
        loop = r[name]
        assert "error" not in loop, loop
        assert loop["cycles"] > 1000 and loop["latency_p50_us"] <= loop["latency_p99_us"] <= loop["latency_max_us"]
        assert 0.0 <= loop["missed_pct"] <= 100.0
