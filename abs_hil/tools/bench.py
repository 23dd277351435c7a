"""The benchmarks behind ``abs-hil bench``: each section measures, prints its figures and,
where there is something to compare with, a ratio measured in the same run. Nothing here
asserts a time: the machines are shared and noisy.

Sections: offline simulation speed, sweep throughput through the Dask engine, the closed loop at
1 kHz and 2 kHz between two processes (udp_multicast in a private network namespace, and
vcan in vcan-vm), codec throughput, decoding a large log (wall time and peak memory), and
with ``soak`` the memory of both nodes over ten minutes of ABS stops.
"""

from __future__ import annotations

import json
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import can

from abs_hil.contract import codec as c
from abs_hil.contract import secoc, secoc_fd
from abs_hil.contract.messages import Truth
from abs_hil.controllers import CONTROLLERS
from abs_hil.controllers.base import BrakeCommand
from abs_hil.core.actuators import ACTUATORS
from abs_hil.nodes.loop import RunConfig, simulate
from abs_hil.tools.netns import in_netns
from plant_emulator.scenario import load_scenario

#: Targets of the performance issue, printed beside the figures.
OFFLINE_TARGET_X = 50.0
LATENCY_P99_TARGET_US = 250.0
MISSED_TARGET_PCT = 0.1
VCAN_VM = Path(os.environ.get("VCAN_VM", Path(__file__).resolve().parents[3] / "shared/tools/vcan-vm/vcan-vm"))

#: A high_mu ABS stop on a bus, in wall seconds with the pause between two stops (measured: 3.7 s
#: simulated and about 0.1 s between): the soak runs as many as fit in its time.
SOAK_STOP_WALL_S = 3.8

#: A long, gentle stop for the closed-loop runs: 130 km/h, a light brake, mu 1.
LONG_STOP_YAML = """name: bench_long_stop
description: A light brake from 130 km/h that lasts about {seconds} s, for timing runs
initial_speed_kmh: 130
exit_speed_kmh: 5
road: {{mu: 1.0}}
driver: {{brake_torque_front_nm: {front}, brake_torque_rear_nm: {rear}}}
vehicle: {{rolling_resistance: 0, drag_area_m2: 0}}   # the brake alone sets the duration
max_time_s: {seconds}
"""


@dataclass(frozen=True)
class BenchConfig:
    quick: bool = False
    soak: bool = False
    loop_seconds: float = 60.0
    soak_seconds: float = 600.0
    decode_frames: int = 1_000_000
    ab_rounds: int = 4  # the real loop against the echo: rounds of A then B ...
    ab_seconds: float = 10.0  # ... each this long

    @classmethod
    def make(cls, quick: bool, soak: bool) -> BenchConfig:
        if quick:
            return cls(quick=True, soak=soak, loop_seconds=4.0, decode_frames=100_000, ab_rounds=2, ab_seconds=3.0)
        return cls(soak=soak)


# --- offline and batch -------------------------------------------------------------------


def offline_speed(cfg: BenchConfig) -> list[dict]:
    """Simulated seconds per wall second, per scenario, controller and actuator (best of 2)."""
    controllers = ("smc-ndob",) if cfg.quick else tuple(CONTROLLERS)
    rows = []
    for scenario in ("high_mu", "low_mu"):
        sc = load_scenario(scenario)
        for controller in controllers:
            for actuator in ACTUATORS:
                runs = [simulate(sc, RunConfig(controller=controller, actuator=actuator)) for _ in range(2)]
                wall = min(r.wall_s for r in runs)
                sim = float(runs[0].series["t"][-1])
                rows.append(
                    {
                        "scenario": scenario,
                        "controller": controller,
                        "actuator": actuator,
                        "sim_s": round(sim, 3),
                        "wall_s": round(wall, 4),
                        "x_real_time": round(sim / wall, 1),
                        "ratio_to_target": round(sim / wall / OFFLINE_TARGET_X, 2),
                    }
                )
    return rows


#: The built-in SMC+NDOB as a plug-in names it: a file's class, loaded by the plug-in host.
PLUGGED_LAW = """from abs_hil.controllers.smc import SlidingModeNdob


class Plugged(SlidingModeNdob):
    name = "plugged"
"""


def plugin_host(cfg: BenchConfig, folder: Path) -> dict:
    """The plug-in host against a built-in called by name: SMC+NDOB on high_mu offline, by
    name and as a file's class, interleaved (best of 3 each); per cycle, the loop's wall time
    and the law's own step (its median), whose difference is the host's and the plant's share."""
    law = folder / "plugged.py"
    law.write_text(PLUGGED_LAW, encoding="utf-8")
    sc = load_scenario("high_mu")
    names = {"builtin": "smc-ndob", "plugin": f"{law}:Plugged"}
    best: dict[str, dict] = {}
    for _ in range(2 if cfg.quick else 3):
        for kind, name in names.items():
            summary = simulate(sc, RunConfig(controller=name)).summary()
            if kind not in best or summary["wall_s"] < best[kind]["wall_s"]:
                best[kind] = summary
    rows = {}
    for kind, s in best.items():
        cycles = s["step_time"]["count"] + 1
        rows[kind] = {
            "cycle_us": round(s["wall_s"] / cycles * 1e6, 2),
            "step_p50_us": s["step_time"]["p50_us"],
            "step_p99_us": s["step_time"]["p99_us"],
            "bd_m": s["bd_m"],
        }
    same = rows["builtin"]["bd_m"] == rows["plugin"]["bd_m"]
    ratio = round(rows["plugin"]["cycle_us"] / rows["builtin"]["cycle_us"], 3)
    return {
        **{f"{k}_{f}": v for k, r in rows.items() for f, v in r.items()},
        "plugin_over_builtin": ratio,
        "same_stop": same,
    }


#: A braking cycle's truth, for the codec's figures.
TRUTH = Truth(33.0, -9.0, (3500.0, 3500.0, 2000.0, 2000.0))
#: The estimator's cost per control period the ECU can afford [us], compiled.
ESTIMATOR_TARGET_US = 3.0


def offline_with_estimation(cfg: BenchConfig) -> dict:
    """SMC+NDOB, ideal actuator, high_mu: the offline speed with the estimator (the default)
    and with truth inputs, side by side (best of 3 each, interleaved)."""
    sc = load_scenario("high_mu")
    walls: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(3):
        for truth in (False, True):
            walls[truth].append(simulate(sc, RunConfig(truth_inputs=truth)).wall_s)
    sim = float(simulate(sc, RunConfig()).series["t"][-1])
    estimated, truth = sim / min(walls[False]), sim / min(walls[True])
    return {
        "estimated_x_real_time": round(estimated, 1),
        "truth_inputs_x_real_time": round(truth, 1),
        "ratio": round(estimated / truth, 3),
        "ratio_to_target": round(estimated / OFFLINE_TARGET_X, 2),
    }


def estimator_cost(cfg: BenchConfig) -> dict:
    """The estimator's cost per control period [us]: its compiled kernel alone and the whole
    ``update`` a controller calls (kernel plus unpacking), on a braking measurement."""
    from abs_hil.contract.messages import Measurement
    from abs_hil.controllers import ControllerConfig
    from abs_hil.controllers.estimation import ALL_WHEELS, VehicleEstimator, estimate_vehicle

    est = VehicleEstimator(ControllerConfig())
    n = 20_000 if cfg.quick else 200_000
    m = Measurement(0.0, (80.0, 80.5, 82.0, 81.5), (-9.0, 0.1), 0.01, (2500.0,) * 4, Truth(30.0, -9.0, (3000.0,) * 4))
    torque = (1200.0, 1210.0, 600.0, 590.0)
    est.update(m, torque)
    p = est._params  # the bench times the kernel as the update calls it
    kernel = _per_call_us(
        lambda k: estimate_vehicle(
            est._memory, est._out, k * 1e-3, m.omega, -9.0, 0.1, 0.01, torque, m.driver_torque, 0, False, ALL_WHEELS, p
        ),
        n,
    )
    update = _per_call_us(lambda k: est.update(m._replace(t=k * 1e-3), torque), n)
    return {
        "kernel_us": round(kernel, 2),
        "update_us": round(update, 2),
        "target_us": ESTIMATOR_TARGET_US,
        "kernel_ratio_to_target": round(kernel / ESTIMATOR_TARGET_US, 2),
    }


def _per_call_us(fn: Callable[[int], object], n: int) -> float:
    """Best of three runs of n calls, per call [us]."""
    best = math.inf
    for _ in range(3):
        start = time.perf_counter()
        for k in range(n):
            fn(k)
        best = min(best, (time.perf_counter() - start) / n * 1e6)
    return best


#: The sweep of the benchmark: high_mu with its road, mass and gains varied (ideal actuator).
BENCH_SWEEP = {
    "name": "bench_high_mu",
    "seed": 1,
    "scenarios": ["high_mu"],
    "parameters": {
        "road.mu": {"uniform": [0.8, 1.1]},
        "vehicle.mass_kg": {"uniform": [1000, 1250]},
        "gains": {"choice": [[14, 10], [17, 12], [20, 14]]},
    },
    "criteria": {"max_lock_s": {"max": 0.15}},
}
SWEEP_OVERHEAD_TARGET = 0.10
SWEEP_SPEEDUP_TARGET = 1.8


_PLAIN_LOOP = """
import json, sys, time
from abs_hil.tools.sweep.engine import run_batch, warm_up
from abs_hil.tools.sweep.spec import parse_spec
spec = parse_spec(json.loads(sys.argv[1]))
warm_up(spec)
t0 = time.perf_counter()
run_batch(spec, range(spec.total_runs))
print(time.perf_counter() - t0)
"""


def _plain_rate(spec_data: dict, stops: int, processes: int) -> float:
    """Stops per second of ``processes`` plain offline loops side by side, each its own process
    running the same stops (timed inside, after the warm-up)."""
    argv = [sys.executable, "-c", _PLAIN_LOOP, json.dumps(spec_data)]
    children = [subprocess.Popen(argv, stdout=subprocess.PIPE, text=True) for _ in range(processes)]
    walls = [float(child.communicate(timeout=600)[0]) for child in children]
    return processes * stops / max(walls)


def sweep_throughput(cfg: BenchConfig, folder: Path) -> dict:
    """Stops per second through the sweep engine against the plain offline loop, in
    alternating rounds (best of each): the plain loop in one process and in two side by side
    (the host's own speed-up: what two cores give two independent processes here), and the
    engine on an embedded Dask cluster of one and of two workers (both started first, their
    start timed apart). The full run also times a 1000-run sweep, its cluster's start included."""
    from contextlib import ExitStack

    from abs_hil.tools.sweep.engine import local_cluster, run_sweep
    from abs_hil.tools.sweep.spec import parse_spec

    stops, rounds = (16, 2) if cfg.quick else (30, 3)
    spec_data = {**BENCH_SWEEP, "samples": stops}
    spec = parse_spec(spec_data)
    best = dict.fromkeys(("plain", "plain_2", 1, 2), 0.0)
    with ExitStack() as stack:
        t0 = time.perf_counter()
        clusters = {n: stack.enter_context(local_cluster(n)) for n in (1, 2)}
        start_s = (time.perf_counter() - t0) / 2
        for round_ in range(rounds):
            best["plain"] = max(best["plain"], _plain_rate(spec_data, stops, 1))
            best["plain_2"] = max(best["plain_2"], _plain_rate(spec_data, stops, 2))
            for n, cluster in clusters.items():
                out = run_sweep(spec, str(folder / f"sweep-{round_}-{n}"), cluster.scheduler_address, progress=False)
                best[n] = max(best[n], stops / (out.wall_s - out.startup_s))
    host_speedup = best["plain_2"] / best["plain"]
    speedup = best[2] / best[1]
    result = {
        "stops": stops,
        "rounds": rounds,
        "stops_per_s_plain_loop": round(best["plain"], 2),
        "stops_per_s_plain_loops_2_processes": round(best["plain_2"], 2),
        "stops_per_s_sweep_1_worker": round(best[1], 2),
        "stops_per_s_sweep_2_workers": round(best[2], 2),
        "engine_overhead_per_core": round(1.0 - best[1] / best["plain"], 3),
        "overhead_target": SWEEP_OVERHEAD_TARGET,
        "speedup_2_workers": round(speedup, 2),
        "speedup_target": SWEEP_SPEEDUP_TARGET,
        "host_speedup_2_processes": round(host_speedup, 2),
        "speedup_ratio_to_host": round(speedup / host_speedup, 2),
        "cluster_start_s": round(start_s, 2),
    }
    if not cfg.quick:
        full = parse_spec({**BENCH_SWEEP, "samples": 1000})
        out = run_sweep(full, str(folder / "sweep-1000"), progress=False)
        result["sweep_1000_runs_wall_s"] = round(out.wall_s, 1)
        result["sweep_1000_runs_workers"] = out.workers
    return result


# --- codec and logs ----------------------------------------------------------------------


def _rate(fn: Callable[[], object], n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return n / (time.perf_counter() - start)


def codec_throughput(cfg: BenchConfig) -> dict:
    """Frames per second: a cycle's sensor frames encoded with E2E, decoded and checked."""
    n = 2000 if cfg.quick else 20000
    tx, rx = c.Codec(), c.Codec(max_delta_counter=15)
    tx.warm_up()
    rx.warm_up()
    frames: list[can.Message] = []

    def encode() -> None:
        frames.extend(c.sensor_frames(tx, len(frames), (90.0,) * 4, (-9.0, 0.0), 0.0, TRUTH))

    per_cycle = len(c.SENSOR_MESSAGES)
    encode_rate = per_cycle * _rate(encode, n // per_cycle)
    it = iter(frames)
    decode_rate = _rate(lambda: rx.decode(next(it)), len(frames))
    command = BrakeCommand((1200.0, 1200.0, 500.0, 500.0))
    command_rate = _rate(lambda: c.torque_command_frame(tx, 3, command), n)
    return {
        "encode_e2e_frames_per_s": round(encode_rate),
        "decode_check_frames_per_s": round(decode_rate),
        "command_encode_per_s": round(command_rate),
        "rejected": rx.rejected,
        "us_per_cycle_both_nodes": round(1e6 * (per_cycle + 1) * (1 / encode_rate + 1 / decode_rate), 1),
    }


def _sign_and_verify_us(signer: secoc.Authenticator, verifier: secoc.Verifier, frames: list) -> tuple[float, float]:
    """Microseconds per command to secure it (the controller) and to prove it (the plant)."""
    start = time.perf_counter()
    secured = [signer.secure("BrakeTorqueCommand", f) for f in frames]
    sign_us = 1e6 * (time.perf_counter() - start) / len(frames)
    start = time.perf_counter()
    for parts in secured:
        for part in parts:
            verifier.accept(part)
    return sign_us, 1e6 * (time.perf_counter() - start) / len(frames)


def secoc_cost(cfg: BenchConfig, folder: Path) -> dict:
    """What --secoc costs: per cycle, the command secured (the controller) and proven (the
    plant), in microseconds, on classic CAN (the frame and its authenticator) and on CAN FD
    (one secured frame, ``--fd``); and the realtime loop at 1 kHz over udp_multicast without
    SecOC, with it, and with it on CAN FD, side by side (the controller's receive-to-send
    latency p50 and p99, and the missed cycles)."""
    n = 500 if cfg.quick else 5000
    key = bytes(range(16))  # a throw-away key for the measurement only
    tx = c.Codec()
    command = BrakeCommand((1200.0, 1200.0, 500.0, 500.0))
    frames = [c.torque_command_frame(tx, k % 16, command) for k in range(n)]
    out: dict = {}
    for label, fd in (("", False), ("fd_", True)):
        signer = secoc_fd.endpoints(tx, key, fd)[0]
        rx_verifier = secoc_fd.endpoints(c.Codec(), key, fd)[1]
        sign_us, verify_us = _sign_and_verify_us(signer, rx_verifier, frames)
        out |= {
            f"{label}sign_us_per_cycle": round(sign_us, 1),
            f"{label}verify_us_per_cycle": round(verify_us, 1),
            f"{label}authenticated": rx_verifier.authenticated,
        }
    key_file = folder / "bench-secoc.key"
    key_file.write_text(key.hex())
    scenario = _long_stop(folder, cfg.loop_seconds)
    loops = {}
    secured = f" --secoc --secoc-key {key_file}"
    for label, extra in (("without", ""), ("with", secured), ("with_fd", secured + " --fd")):
        inner = (
            f"{sys.executable} -m abs_hil run --interface udp_multicast --channel 239.74.163.9 --mode realtime "
            f"--rate 1000 --control-period 0.001 --scenario {scenario} --no-log --format json "
            f"--timeout {cfg.loop_seconds + 60:g}{extra} | tr -d '\\n'; echo"
        )
        figures = _loop_figures(_run_loop(in_netns(inner), cfg.loop_seconds + 120), 1000.0, "udp_multicast")
        loops[label] = {k: figures[k] for k in ("latency_p50_us", "latency_p99_us", "missed_pct")}
    without = loops["without"]
    for label in ("without", "with", "with_fd"):
        out[f"loop_{label}"] = loops[label]
    for label in ("with", "with_fd"):
        p99 = loops[label]["latency_p99_us"]
        ratio = round(p99 / without["latency_p99_us"], 2) if p99 and without["latency_p99_us"] else None
        out["latency_p99_ratio" + label[4:]] = ratio
    return out


def _write_log(path: Path, frames: int) -> None:
    """A candump-format log of ``frames`` valid frames (sensor cycles and commands)."""
    tx = c.Codec()
    t = time.time()
    with can.Logger(str(path)) as writer:
        k = 0
        while k < frames:
            for frame in c.sensor_frames(tx, k, (90.0,) * 4, (-9.0, 0.0), 0.0, TRUTH):
                frame.timestamp = t + k * 1e-4
                writer.on_message_received(frame)
                k += 1


def _decode_child(log: Path, out: Path) -> tuple[float, int]:
    """Wall time [s] and peak RSS [kB] of ``abs-hil decode`` as its own process (measured by
    a small parent that waits for it and reads its children's resource usage)."""
    script = (
        "import resource,subprocess,sys,time;t=time.perf_counter();"
        "r=subprocess.run(sys.argv[1:],stdout=subprocess.DEVNULL,stderr=subprocess.PIPE,text=True);"
        "print(r.returncode,time.perf_counter()-t,resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss);"
        "print(r.stderr.strip().splitlines()[-1:] if r.returncode else '')"
    )
    p = subprocess.run(
        [sys.executable, "-c", script, sys.executable, "-m", "abs_hil", "decode", str(log), "-o", str(out)],
        capture_output=True,
        text=True,
    )
    code, wall, rss = p.stdout.split("\n")[0].split()
    if code != "0":
        raise RuntimeError(f"abs-hil decode failed: {p.stdout.splitlines()[-1]}")
    return float(wall), int(rss)


def decode_log(cfg: BenchConfig) -> dict:
    """``abs-hil decode`` of a large log and of one a tenth its size: wall time, frames/s and
    peak memory (the ratio shows whether memory grows with the log)."""
    with tempfile.TemporaryDirectory() as tmp:
        big, small = Path(tmp) / "big.log", Path(tmp) / "small.log"
        _write_log(big, cfg.decode_frames)
        _write_log(small, cfg.decode_frames // 10)
        wall_big, rss_big = _decode_child(big, Path(tmp) / "big.csv")
        wall_small, rss_small = _decode_child(small, Path(tmp) / "small.csv")
    return {
        "frames": cfg.decode_frames,
        "wall_s": round(wall_big, 2),
        "frames_per_s": round(cfg.decode_frames / wall_big),
        "peak_rss_mb": round(rss_big / 1024, 1),
        "peak_rss_mb_tenth_log": round(rss_small / 1024, 1),
        "rss_ratio_10x_log": round(rss_big / max(rss_small, 1), 3),
        "wall_ratio_10x_log": round(wall_big / wall_small, 2),
    }


# --- the closed loop over a real transport ------------------------------------------------


def _long_stop(folder: Path, seconds: float) -> Path:
    """A scenario whose stop lasts about ``seconds``: without rolling resistance and drag,
    a constant light brake, m dv = F dt, split 60/40 front/rear."""
    total = 1100.0 * (130.0 - 5.0) / 3.6 / seconds * 0.353  # N m over the four wheels
    path = folder / f"long_stop_{seconds:g}.yaml"
    path.write_text(LONG_STOP_YAML.format(seconds=seconds + 30.0, front=0.3 * total, rear=0.2 * total))
    return path


def _loop_figures(run: dict, rate_hz: float, transport: str) -> dict:
    plant, ctrl = run["plant"], run.get("controller_node") or {}
    latency = ctrl.get("latency", {})
    lateness = plant.get("lateness") or {}
    cycles = plant["steps"] + 1
    missed = 100.0 * plant["missing_commands"] / cycles
    return {
        "transport": transport,
        "rate_hz": rate_hz,
        "seconds": round(run["sim_s"], 1),
        "cycles": cycles,
        "latency_p50_us": latency.get("p50_us"),
        "latency_p99_us": latency.get("p99_us"),
        "latency_p99.9_us": latency.get("p99.9_us"),
        "latency_max_us": latency.get("max_us"),
        "lateness_p99_us": lateness.get("p99_us"),
        "lateness_max_us": lateness.get("max_us"),
        "missed_pct": round(missed, 3),
        "latency_p99_ratio_to_target": round((latency.get("p99_us") or 0) / LATENCY_P99_TARGET_US, 2),
        "missed_ratio_to_target": round(missed / MISSED_TARGET_PCT, 1),
        "base_braking_cycles": plant["base_braking_cycles"],
    }


def _run_loop(command: list[str], timeout: float) -> dict:
    p = subprocess.run(command, capture_output=True, text=True, timeout=timeout)
    lines = [x for x in p.stdout.splitlines() if x.startswith("{")]
    if p.returncode not in (0, 1) or not lines:
        reason = (p.stderr.strip().splitlines() or [f"exit {p.returncode}"])[-1]
        raise RuntimeError(reason)
    return json.loads(lines[-1])


def closed_loop(cfg: BenchConfig, folder: Path, rate_hz: float, realtime: bool = False) -> dict:
    """Plant and controller as two processes in realtime over udp_multicast, in a private
    network namespace of their own; ``realtime``: under SCHED_FIFO, each pinned to a CPU."""
    scenario = _long_stop(folder, cfg.loop_seconds)
    rt = " --rt-priority 50 --pin-cpus" if realtime else ""
    inner = (
        f"{sys.executable} -m abs_hil run --interface udp_multicast --channel 239.74.163.9 --mode realtime "
        f"--rate {rate_hz:g} --control-period {1.0 / rate_hz!r} --scenario {scenario} --no-log --format json "
        f"--timeout {cfg.loop_seconds + 60:g}{rt} | tr -d '\\n'; echo"
    )
    run = _run_loop(in_netns(inner), cfg.loop_seconds + 120)
    figures = _loop_figures(run, rate_hz, "udp_multicast (namespace)")
    return {**figures, "sched_fifo_and_pinned": realtime}


def closed_loop_vcan(cfg: BenchConfig, folder: Path, rate_hz: float) -> dict:
    """The same over real vcan0 inside vcan-vm (a User-Mode-Linux guest with one CPU)."""
    if not VCAN_VM.is_file() or not shutil.which("linux"):
        raise RuntimeError(f"vcan-vm not available ({VCAN_VM}; needs user-mode-linux)")
    scenario = _long_stop(folder, cfg.loop_seconds)
    inner = (
        f"{sys.executable} -m abs_hil run --iface vcan0 --mode realtime --rate {rate_hz:g} "
        f"--control-period {1.0 / rate_hz!r} --scenario {scenario} --no-log "
        f"--format json --timeout {cfg.loop_seconds * 2 + 60:g} | tr -d '\\n'; echo"
    )
    command = [str(VCAN_VM), "--timeout", str(int(cfg.loop_seconds * 2 + 120)), "--", "bash", "-c", inner]
    run = _run_loop(command, cfg.loop_seconds * 2 + 200)
    return _loop_figures(run, rate_hz, "vcan0 (vcan-vm, one CPU)")


#: How each transport runs the nodes: the bus arguments, and how a script runs there.
AB_TRANSPORTS = {
    "udp_multicast": "--interface udp_multicast --channel 239.74.163.9",
    "virtual": "--interface virtual --channel bench",
    "vcan0": "--iface vcan0",
}
#: A tester flooding the controller with ReadDataByIdentifier: its loop's p99 against the same
#: loop without it (issue #38's target).
DIAG_P99_TARGET_X = 1.2
#: The echo's targets for the real loop (ratios): latency p99, missed cycles.
ECHO_P99_TARGET_X = 1.5
ECHO_MISSED_TARGET_X = 2.0


def _ab_script(cfg: BenchConfig, transport: str, scenario: Path, rate_hz: float) -> str:
    """A shell script that runs the echo and the real loop in turn, ``ab_rounds`` times, each
    printing one JSON line tagged with what it was."""
    bus, py, secs = AB_TRANSPORTS[transport], f"{sys.executable} -m abs_hil", cfg.ab_seconds
    if transport == "virtual":  # one process, two threads, as 'abs-hil run' has it there
        echo = f"{py} echo both {bus} --rate {rate_hz:g} --seconds {secs:g} --format json | tr -d '\\n'"
    else:  # two processes
        echo = (
            f"{py} echo controller {bus} --format json > /tmp/abs_hil_echo_$$.json & "
            f"sleep 1; {py} echo plant {bus} --rate {rate_hz:g} --seconds {secs:g} --format json "
            f"| tr -d '\\n'; wait; printf ', '; tr -d '\\n' < /tmp/abs_hil_echo_$$.json"
        )
        echo = f"{{ printf '['; {echo}; printf ']'; }}"
    loop = (
        f"{py} run {bus} --mode realtime --rate {rate_hz:g} --scenario {scenario} --no-log --format json "
        f"--timeout {secs + 60:g} | tr -d '\\n'"
    )
    one = f"printf 'echo '; {echo}; echo; printf 'loop '; {loop}; echo"
    return "; ".join([one] * cfg.ab_rounds)


def _ab_rows(stdout: str) -> tuple[list[dict], list[dict]]:
    """The echo's and the loop's figures, round by round, from the script's output."""
    echoes, loops = [], []
    for line in stdout.splitlines():
        tag, _, body = line.partition(" ")
        if tag not in ("echo", "loop") or not body.strip():
            continue
        data = json.loads(body)
        if tag == "echo":
            parts = data if isinstance(data, list) else [data]
            merged = {k: v for part in parts for k, v in part.items()}
            lat, plant = merged["controller"]["latency"], merged["plant"]
            echoes.append(_ab_figures(lat, plant["missing_commands"], plant["cycles"]))
        else:
            plant, ctrl = data["plant"], data.get("controller_node") or {}
            loops.append(_ab_figures(ctrl.get("latency", {}), plant["missing_commands"], plant["steps"] + 1))
    return echoes, loops


def _ab_figures(latency: dict, missing: int, cycles: int) -> dict:
    return {
        "latency_p50_us": latency.get("p50_us"),
        "latency_p99_us": latency.get("p99_us"),
        "latency_p99.9_us": latency.get("p99.9_us"),
        "missed_pct": round(100.0 * missing / max(cycles, 1), 3),
        "cycles": cycles,
    }


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])


def _ratio(loop: float, echo: float) -> float | None:
    return round(loop / echo, 2) if echo else None


def loop_against_echo(
    cfg: BenchConfig, folder: Path, transport: str, rate_hz: float = 1000.0, rounds: int | None = None
) -> dict:
    """The realtime loop against the transport's own limit, side by side: the echo (``abs-hil
    echo``: the same frames, the same process layout, nothing else done) and the real loop in
    turn (A/B/A/B), ``rounds`` (default ``ab_rounds``) rounds of ``ab_seconds``. Each figure
    is the median over the rounds; each ratio is the loop's median over the echo's (None
    where the echo's is 0)."""
    cfg = replace(cfg, ab_rounds=rounds or cfg.ab_rounds)
    scenario = _long_stop(folder, cfg.ab_seconds)
    script = _ab_script(cfg, transport, scenario, rate_hz)
    # a node's start (numba's import and cache) takes up to a minute in vcan-vm's one CPU
    start_s = 150 if transport == "vcan0" else 60
    timeout = cfg.ab_rounds * (2 * cfg.ab_seconds + 2 * start_s) + 120
    if transport == "udp_multicast":
        command = in_netns(script)
    elif transport == "vcan0":
        if not VCAN_VM.is_file() or not shutil.which("linux"):
            raise RuntimeError(f"vcan-vm not available ({VCAN_VM}; needs user-mode-linux)")
        command = [str(VCAN_VM), "--timeout", str(int(timeout)), "--", "bash", "-c", script]
    else:
        command = ["sh", "-c", script]
    p = subprocess.run(command, capture_output=True, text=True, timeout=timeout + 60)
    echoes, loops = _ab_rows(p.stdout)
    if not echoes or len(echoes) != len(loops):
        reason = (p.stderr.strip().splitlines() or [f"exit {p.returncode}"])[-1]
        raise RuntimeError(f"{len(echoes)} echo and {len(loops)} loop rounds finished: {reason}")
    keys = ("latency_p50_us", "latency_p99_us", "latency_p99.9_us", "missed_pct")
    echo = {k: round(_median([r[k] for r in echoes]), 3) for k in keys}
    loop = {k: round(_median([r[k] for r in loops]), 3) for k in keys}
    ratios = {k.removesuffix("_us").removesuffix("_pct"): _ratio(loop[k], echo[k]) for k in keys}
    return {
        "transport": transport + (" (namespace)" if transport == "udp_multicast" else ""),
        "rate_hz": rate_hz,
        "rounds": len(loops),
        "seconds_each": cfg.ab_seconds,
        "loop": loop,
        "echo": echo,
        "ratio": ratios,
        "latency_p99_ratio_to_target": None
        if ratios["latency_p99"] is None
        else round(ratios["latency_p99"] / ECHO_P99_TARGET_X, 2),
        "missed_ratio_to_target": None
        if ratios["missed"] is None
        else round(ratios["missed"] / ECHO_MISSED_TARGET_X, 2),
        "rounds_echo": echoes,
        "rounds_loop": loops,
    }


#: Lockstep targets (x real time): on the embedded virtual bus, and between two processes.
LOCKSTEP_TARGET_X = {"virtual": 10.0, "udp_multicast": 5.0}


#: A tester's process on the loop's bus, listening for the controller's responses until SIGTERM.
TESTER_PREAMBLE = """
import signal, sys, time
import can
from abs_hil.contract import diagnostics as d
from abs_hil.nodes.bus import BusSpec, open_bus
done = []
signal.signal(signal.SIGTERM, lambda *_: done.append(1))
bus = open_bus(BusSpec("udp_multicast", sys.argv[1]), filters=[d.RESPONSE_ID])
"""
#: A tester asking ReadDataByIdentifier (three DIDs: a response in a first frame, the tester's
#: flow control and two consecutive frames, as udsoncan's client has it) as fast as the
#: controller answers, until SIGTERM; it prints how many positive responses it had. In raw
#: ISO-TP frames: the tester's own Python (another machine's on a bench) costs least here.
FLOOD_SCRIPT = (
    TESTER_PREAMBLE
    + """
dids = (d.VEHICLE_SPEED, d.WHEEL_SPEEDS, d.CONTROLLER_STATE)
ask = bytes((7, 0x22)) + b"".join(did.to_bytes(2, "big") for did in dids)
go_on = bytes((0x30, 0, 0)).ljust(8, bytes((d.PADDING,)))
send = lambda data: bus.send(can.Message(arbitration_id=d.REQUEST_ID, data=data, is_extended_id=False))
answered = 0
while not done:
    send(ask)
    need, got, deadline = 0, 0, time.monotonic() + 0.2
    while not done and time.monotonic() < deadline:
        m = bus.recv(0.05)
        if m is None:
            continue
        kind = m.data[0] >> 4
        if kind == 0:
            need, got = (m.data[0], m.data[0]) if m.data[1] == 0x62 else (0, 0)
        elif kind == 1:
            need, got = ((m.data[0] & 15) << 8 | m.data[1], 6) if m.data[2] == 0x62 else (0, 0)
            send(go_on)
        elif kind == 2 and need:
            got += 7
        if need and got >= need:
            answered += 1
            break
        if not need:
            break
print(answered, flush=True)
"""
)


#: The same tester's process, attached and silent: its receive alone (udp_multicast filters in
#: Python, so it reads every frame of the loop) on the nodes' two cores.
IDLE_TESTER_SCRIPT = (
    TESTER_PREAMBLE
    + """
while not done:
    bus.recv(0.2)
"""
)


def diag_flood(cfg: BenchConfig, folder: Path, rate_hz: float = 1000.0) -> dict:
    """The realtime loop (two processes over udp_multicast in a private namespace) without a
    tester, with a silent one attached, and with one flooding ReadDataByIdentifier, in turn
    (``ab_rounds`` rounds of ``ab_seconds``): the controller's latency p99 and the missed
    commands of each, their medians, the flooded p99's ratio to the plain one (target at most
    ``DIAG_P99_TARGET_X``) and to the silent tester's (what the requests add to the tester's
    presence on these cores), and the requests answered."""
    scenario = _long_stop(folder, cfg.ab_seconds)
    channel = "239.74.163.9"
    py = f"{sys.executable} -m abs_hil"
    loop = (
        f"{py} run --interface udp_multicast --channel {channel} --mode realtime --rate {rate_hz:g} "
        f"--scenario {scenario} --no-log --format json --timeout {cfg.ab_seconds + 60:g} | tr -d '\\n'"
    )
    # on a bench the tester is another machine: here it shares the nodes' two cores, at the
    # idle policy, so that it runs only on CPU time the nodes do not want
    tester = f"chrt --idle 0 {sys.executable} -c"
    flood = f"{tester} '{FLOOD_SCRIPT}' {channel} > {folder}/flood.txt"
    one = (
        f"printf 'plain '; {loop}; echo; "
        f"{tester} '{IDLE_TESTER_SCRIPT}' {channel} & F=$!; printf 'silent '; {loop}; echo; kill -TERM $F; wait $F; "
        f"{flood} & F=$!; printf 'flooded '; {loop}; echo; kill -TERM $F; wait $F; "
        f"printf 'answered '; cat {folder}/flood.txt"
    )
    run = subprocess.run(
        in_netns("; ".join([one] * cfg.ab_rounds)),
        capture_output=True,
        text=True,
        timeout=cfg.ab_rounds * (3 * cfg.ab_seconds + 220) + 120,
    )
    rows: dict[str, list[dict]] = {"plain": [], "silent": [], "flooded": []}
    answered: list[int] = []
    served: list[int] = []
    service_us: list[dict] = []  # the server's own time per turn, as the controller measured it
    for line in run.stdout.splitlines():
        tag, _, body = line.partition(" ")
        if tag == "answered" and body.strip().isdigit():
            answered.append(int(body))
        elif tag in rows and body.strip():
            data = json.loads(body)
            ctrl = data.get("controller_node") or {}
            rows[tag].append(
                _ab_figures(ctrl.get("latency", {}), data["plant"]["missing_commands"], data["plant"]["steps"] + 1)
            )
            if tag == "flooded":
                uds = (ctrl.get("diagnostics") or {}).get("uds") or {}
                served.append(uds.get("requests_in_run", 0))
                service_us.append(uds.get("service_time", {}))
    if not all(rows.values()):
        raise RuntimeError((run.stderr.strip().splitlines() or [f"exit {run.returncode}"])[-1])
    medians = {
        tag: {k: _median([r[k] for r in found if r[k] is not None]) for k in ("latency_p99_us", "missed_pct")}
        for tag, found in rows.items()
    }
    return {
        "transport": "udp_multicast (namespace)",
        "rate_hz": rate_hz,
        "rounds": len(rows["flooded"]),
        "seconds_each": cfg.ab_seconds,
        "plain": medians["plain"],
        "silent_tester": medians["silent"],
        "flooded": medians["flooded"],
        "p99_ratio": _ratio(medians["flooded"]["latency_p99_us"], medians["plain"]["latency_p99_us"]),
        "p99_ratio_target": DIAG_P99_TARGET_X,
        "p99_ratio_to_silent_tester": _ratio(medians["flooded"]["latency_p99_us"], medians["silent"]["latency_p99_us"]),
        "requests_answered_per_round": answered,
        "requests_served_in_run_per_round": served,
        "requests_per_s_in_run": round(
            _median([n * rate_hz / r["cycles"] for n, r in zip(served, rows["flooded"], strict=True)]), 1
        ),
        "server_turn_us": service_us,
    }


def _lockstep_echo_script(transport: str, seconds: float) -> str:
    """The echo in lockstep on the transport, the way ``abs-hil run`` lays the nodes out."""
    bus, py = AB_TRANSPORTS[transport], f"{sys.executable} -m abs_hil echo"
    if transport == "virtual":
        return f"{py} both {bus} --mode lockstep --seconds {seconds:g} --format json | tr -d '\\n'; echo"
    return (
        f"{py} controller {bus} --mode lockstep --format json > /dev/null & sleep 1; "
        f"{py} plant {bus} --mode lockstep --seconds {seconds:g} --format json | tr -d '\\n'; echo; wait"
    )


def lockstep_speed(cfg: BenchConfig, transport: str) -> dict:
    """``abs-hil run`` in lockstep, high_mu SMC+NDOB: simulated seconds per wall second of
    the run itself (the nodes' start-up excluded), beside the transport's own lockstep
    ceiling (the echo exchanging the same frames as fast as the answers come, as many
    cycles as the stop has); best of 2 each, alternating (1 each with --quick)."""
    bus = AB_TRANSPORTS[transport]
    inner = f"{sys.executable} -m abs_hil run {bus} --scenario high_mu --no-log --format json | tr -d '\\n'; echo"
    wrap = in_netns if transport == "udp_multicast" else (lambda script: ["sh", "-c", script])
    runs, echoes = [], []
    for _ in range(1 if cfg.quick else 2):
        run = _run_loop(wrap(inner), 300)
        runs.append(run["sim_s"] / run["wall_s"])
        echo = _run_loop(wrap(_lockstep_echo_script(transport, run["sim_s"])), 300)
        echoes.append(echo["plant"]["x_real_time"])
    best, ceiling = round(max(runs), 2), round(max(echoes), 2)  # the ratios are of the printed figures
    return {
        "transport": transport + (" (namespace, two processes)" if transport == "udp_multicast" else " (one process)"),
        "x_real_time": best,
        "ratio_to_target": round(best / LOCKSTEP_TARGET_X[transport], 2),
        "echo_x_real_time": ceiling,
        "ratio_to_echo": round(best / ceiling, 3),
    }


def soak(cfg: BenchConfig, folder: Path) -> dict:
    """Both nodes as long-lived processes for ``soak_seconds`` at 1 kHz (namespace): the
    controller serving, the plant running high_mu ABS stops one after another
    (``--stops``); their resident memory sampled from /proc every 30 s. Growth is the
    last sample minus the first (at 30 s, once both are warm)."""
    stops = max(1, round(cfg.soak_seconds / SOAK_STOP_WALL_S))
    bus = "--interface udp_multicast --channel 239.74.163.9"
    sampler = (
        "rss() { for p in $C $P; do n=$(tr '\\0' ' ' < /proc/$p/cmdline | grep -o 'abs_hil [a-z]*' | cut -d' ' -f2); "
        "echo \"rss $n $(grep VmRSS /proc/$p/status | tr -s ' ' | cut -d' ' -f2)\"; done; }; "
    )
    py = f"{sys.executable} -m abs_hil"
    inner = (
        f"{sampler}{py} controller {bus} --format json > {folder}/soak_controller.json 2>/dev/null & C=$!; "
        f"{py} plant {bus} --scenario high_mu --mode realtime --stops {stops} --format json "
        f"> {folder}/soak_plant.json 2>/dev/null & P=$!; "
        "while kill -0 $P 2>/dev/null; do sleep 30; kill -0 $P 2>/dev/null && rss >&2; done; "
        "kill -INT $C; wait $C; wait $P"
    )
    p = subprocess.run(
        in_netns(inner),
        capture_output=True,
        text=True,
        timeout=cfg.soak_seconds * 2 + 300,
    )
    samples: dict[str, list[int]] = {}
    for line in p.stderr.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "rss" and parts[2].isdigit():
            samples.setdefault(parts[1], []).append(int(parts[2]))
    plant = json.loads((folder / "soak_plant.json").read_text() or "{}")
    ctrl = json.loads((folder / "soak_controller.json").read_text() or "{}")
    out: dict = {
        "stops": plant.get("stops"),
        "seconds": round(sum(s["plant"]["steps"] for s in plant.get("each", [])) / 1000.0, 1),
        "bd_ratio": plant.get("bd_ratio"),
        "fallback_stops": plant.get("fallback_stops"),
        "missed_pct": round(100.0 * plant.get("missing_commands", 0) / max(1, plant.get("steps", 0)), 3),
        "controller_runs": ctrl.get("runs_started"),
        "controller_latency_p99_us": (ctrl.get("latency") or {}).get("p99_us"),
    }
    for node, kb in samples.items():
        out[f"{node}_rss_mb"] = {
            "samples": len(kb),
            "at_30_s": round(kb[0] / 1024, 1),
            "last": round(kb[-1] / 1024, 1),
            "max": round(max(kb) / 1024, 1),
            "growth_mb": round((kb[-1] - kb[0]) / 1024, 2),
            "every_30_s": [round(v / 1024, 1) for v in kb],
        }
    return out


def self_peak_rss_mb() -> float:
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
