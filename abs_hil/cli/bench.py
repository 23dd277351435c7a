"""``abs-hil bench``: the performance figures, each with its ratio to the target."""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from abs_hil.cli.common import add_format_argument, print_json


def add_subparser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser(
        "bench",
        help="measure offline speed, sweep throughput, the closed loop's timing, codec and log throughput",
        description="Print the performance figures, each with its ratio to the target where "
        "there is one, and the realtime loop beside the transport's own limit (abs-hil echo, "
        "measured in turn with it). --quick takes about three minutes (short loops, a 100k-frame "
        "log, no vcan); the full run about 20 min; --soak adds a 10-minute realtime run.",
    )
    parser.add_argument("--quick", action="store_true", help="a fast subset (about three minutes)")
    parser.add_argument("--soak", action="store_true", help="also a 10-minute realtime soak: memory of both nodes")
    add_format_argument(parser)
    parser.set_defaults(func=run)


def machine() -> dict:
    import os

    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "kernel": platform.release(),
        "processor": _cpu_model(),
    }


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run(args: argparse.Namespace) -> int:
    from abs_hil.tools import bench as b

    cfg = b.BenchConfig.make(args.quick, args.soak)
    results: dict = {"machine": machine(), "quick": cfg.quick}
    start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="abs-hil-bench-") as tmp:
        folder = Path(tmp)
        sections: list[tuple[str, Callable[[], object]]] = [
            ("offline", lambda: b.offline_speed(cfg)),
            ("offline_estimation", lambda: b.offline_with_estimation(cfg)),
            ("estimator", lambda: b.estimator_cost(cfg)),
            ("plugin_host", lambda: b.plugin_host(cfg, folder)),
            ("sweep", lambda: b.sweep_throughput(cfg, folder)),
            ("codec", lambda: b.codec_throughput(cfg)),
            ("secoc", lambda: b.secoc_cost(cfg, folder)),
            ("decode_log", lambda: b.decode_log(cfg)),
            ("loop_1khz", lambda: b.closed_loop(cfg, folder, 1000.0)),
            ("loop_1khz_fifo", lambda: b.closed_loop(cfg, folder, 1000.0, realtime=True)),
            ("loop_2khz_fifo", lambda: b.closed_loop(cfg, folder, 2000.0, realtime=True)),
            ("loop_vs_echo_udp", lambda: b.loop_against_echo(cfg, folder, "udp_multicast")),
            ("loop_vs_echo_virtual", lambda: b.loop_against_echo(cfg, folder, "virtual")),
            ("lockstep_virtual", lambda: b.lockstep_speed(cfg, "virtual")),
            ("lockstep_udp", lambda: b.lockstep_speed(cfg, "udp_multicast")),
            ("diag_flood", lambda: b.diag_flood(cfg, folder)),
        ]
        if not cfg.quick:
            sections.append(("loop_vcan_1khz", lambda: b.closed_loop_vcan(cfg, folder, 1000.0)))
            sections.append(("loop_vcan_200hz", lambda: b.closed_loop_vcan(cfg, folder, 200.0)))
            # vcan-vm's one CPU: 200 Hz, as its own loop section shows, and two rounds
            sections.append(("loop_vs_echo_vcan", lambda: b.loop_against_echo(cfg, folder, "vcan0", 200.0, rounds=2)))
        if cfg.soak:
            sections.append(("soak", lambda: b.soak(cfg, folder)))
        for name, section in sections:
            print(f"abs-hil bench: {name} ...", file=sys.stderr, flush=True)
            t0 = time.perf_counter()
            try:
                results[name] = section()
            except Exception as exc:  # a section that cannot run here is reported, the rest go on
                results[name] = {"error": f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"}
            results.setdefault("section_wall_s", {})[name] = round(time.perf_counter() - t0, 1)
    results["wall_s"] = round(time.perf_counter() - start, 1)
    if args.format == "json":
        print_json(results)
    else:
        print(format_text(results))
    return 0


def _kv(d: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in d.items())


def _against_echo(name: str, ab: dict) -> str:
    """The real loop's figures beside the echo's, and their ratios."""
    if "error" in ab:
        return f"{name}: {_kv(ab)}"
    head = f"{name}: {ab['transport']}, {ab['rounds']} rounds of {ab['seconds_each']:g} s, loop / echo:"
    rows = [
        f"  {key:16} {ab['loop'][key]:>9} / {ab['echo'][key]:<9} = {ab['ratio'][short]}x"
        for key, short in (
            ("latency_p50_us", "latency_p50"),
            ("latency_p99_us", "latency_p99"),
            ("latency_p99.9_us", "latency_p99.9"),
            ("missed_pct", "missed"),
        )
    ]
    return "\n".join([head, *rows])


def format_text(r: dict) -> str:
    from abs_hil.tools.bench import OFFLINE_TARGET_X

    m = r["machine"]
    lines = [f"abs-hil bench on {m['processor']}, {m['cpus']} CPUs, Python {m['python']} ({r['wall_s']} s)"]
    offline = r.get("offline")
    if isinstance(offline, list):
        lines.append(f"offline speed (x real time; target {OFFLINE_TARGET_X:g}x):")
        for row in offline:
            lines.append(
                f"  {row['scenario']:8} {row['controller']:10} {row['actuator']:9} {row['x_real_time']:6.1f}x "
                f"({row['ratio_to_target']:.2f} of target)"
            )
    elif offline:
        lines.append(f"offline: {_kv(offline)}")
    for name in (
        "offline_estimation",
        "estimator",
        "plugin_host",
        "sweep",
        "codec",
        "secoc",
        "decode_log",
        "loop_1khz",
        "loop_1khz_fifo",
        "loop_2khz_fifo",
        "loop_vcan_1khz",
        "loop_vcan_200hz",
        "lockstep_virtual",
        "lockstep_udp",
        "diag_flood",
        "soak",
    ):
        if name in r:
            lines.append(f"{name}: {_kv(r[name])}")
    for name in ("loop_vs_echo_udp", "loop_vs_echo_virtual", "loop_vs_echo_vcan"):
        if name in r:
            lines.append(_against_echo(name, r[name]))
    return "\n".join(lines)
