"""The controller's diagnostics: the DTC status byte over operation cycles against ISO 14229-1
Annex D, the DTC file under SIGKILL, the UDS server through udsoncan's client on the virtual
bus (every service, positive and negative), bad requests, and DTCs set by a fault in a run."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import can
import pytest
from netns import ABS_HIL, GROUP, in_netns, needs_netns

from abs_hil.contract import codec as c
from abs_hil.contract import diagnostics as d
from abs_hil.contract.codec import Codec
from abs_hil.core.hydraulics import APPLY, DUMP, HOLD
from abs_hil.nodes import dtc as dtc_module
from abs_hil.nodes.bus import BusSpec, open_bus
from abs_hil.nodes.controller_node import ControllerService, ServiceConfig, controller_filter_ids
from abs_hil.nodes.dtc import AGING_CYCLES, DtcMemory
from abs_hil.nodes.loop import RunConfig, controller_config, default_gains
from abs_hil.nodes.plant_node import PlantNodeConfig
from abs_hil.nodes.uds.server import TASK_PERIOD_S, UdsServer
from abs_hil.tools.diag import DiagError
from abs_hil.tools.diag import Tester as UdsTester
from abs_hil.tools.runner import run_in_process
from conftest import scenario

FL_LOST = d.DTC_BY_FAULT["wheel_FL_signal_lost"].number
TF, TFTOC, PDTC, CDTC = d.TEST_FAILED, d.TEST_FAILED_THIS_CYCLE, d.PENDING, d.CONFIRMED
TNCSLC, TFSLC, TNCTOC, WIR = (
    d.NOT_COMPLETED_SINCE_CLEAR,
    d.FAILED_SINCE_CLEAR,
    d.NOT_COMPLETED_THIS_CYCLE,
    d.WARNING_INDICATOR,
)


# --- the status byte ------------------------------------------------------------------------
#: Annex D, step by step for a bus-integrity DTC (no lamp; confirmed after 2 failed cycles in a
#: row, healed after 3 clean ones): (event, the status after it). "start"/"end": an operation
#: cycle's bounds; "fail": its test fails; "clear": ClearDiagnosticInformation.
ANNEX_D_PENDING_FIRST = [
    ("initial", TNCSLC | TNCTOC),  # 0x50: never tested since the clear
    ("start", TNCSLC | TNCTOC),
    ("fail", TF | TFTOC | PDTC | TFSLC),  # failed once: pending, not confirmed
    ("end", TF | TFTOC | PDTC | TFSLC),  # a failed cycle leaves it failed and pending
    ("start", TF | PDTC | TFSLC | TNCTOC),  # a new cycle: this cycle's bits start over
    ("fail", TF | TFTOC | PDTC | CDTC | TFSLC),  # the 2nd failed cycle in a row confirms it
    ("end", TF | TFTOC | PDTC | CDTC | TFSLC),
    ("start", TF | PDTC | CDTC | TFSLC | TNCTOC),
    ("end", CDTC | TFSLC),  # a clean cycle: passed, not pending, still confirmed
    ("start", CDTC | TFSLC | TNCTOC),
    ("end", CDTC | TFSLC),
    ("start", CDTC | TFSLC | TNCTOC),
    ("end", TFSLC),  # the 3rd clean cycle heals it: no longer confirmed, failed since the clear
    ("clear", TNCSLC | TNCTOC),  # a clear: 0x50 again
]
#: The same for a DTC that lights the ABS lamp: confirmed, with the lamp, at its first failure.
ANNEX_D_LAMP = [
    ("start", TNCSLC | TNCTOC),
    ("fail", TF | TFTOC | PDTC | CDTC | TFSLC | WIR),
    ("end", TF | TFTOC | PDTC | CDTC | TFSLC | WIR),
    ("start", TF | PDTC | CDTC | TFSLC | TNCTOC | WIR),
    ("end", CDTC | TFSLC),  # a clean cycle puts the lamp out; the DTC stays confirmed
    ("start", CDTC | TFSLC | TNCTOC),
    ("fail", TF | TFTOC | PDTC | CDTC | TFSLC | WIR),  # again: the aging starts over
    ("end", TF | TFTOC | PDTC | CDTC | TFSLC | WIR),
    ("clear", TNCSLC | TNCTOC),
    ("start", TNCSLC | TNCTOC),
    ("end", 0),  # tested and passed: every bit clear
]
E2E_CRC = d.DTC_BY_FAULT["e2e_crc"].number


@pytest.mark.parametrize(("number", "table"), [(E2E_CRC, ANNEX_D_PENDING_FIRST), (FL_LOST, ANNEX_D_LAMP)])
def test_status_byte_follows_annex_d(number: int, table: list[tuple[str, int]]) -> None:
    assert AGING_CYCLES == 3  # the tables' assumption
    assert (d.DTC_BY_NUMBER[E2E_CRC].confirm_cycles, d.DTC_BY_NUMBER[FL_LOST].confirm_cycles) == (2, 1)
    memory = DtcMemory()
    for event, expected in table:
        if event == "start":
            memory.start_cycle()
        elif event == "fail":
            memory.fail(number, {})
        elif event == "end":
            memory.end_cycle(set(memory.records))
        elif event == "clear":
            memory.clear()
        assert memory.status_of(number) == expected, f"after {event}: {memory.status_of(number):#04x}"


def test_a_cycle_that_did_not_test_keeps_its_status_and_a_clean_one_ages_only_the_tested() -> None:
    memory = DtcMemory()
    memory.start_cycle()
    memory.fail(FL_LOST, {})
    memory.end_cycle(set())  # nothing completed in it (e.g. no sensor cycle)
    memory.start_cycle()
    memory.end_cycle(set())  # an untested cycle neither passes nor ages
    assert memory.status_of(FL_LOST) == TF | PDTC | CDTC | TFSLC | TNCTOC | WIR
    assert memory.records[FL_LOST].occurrences == 1


def test_snapshot_is_the_first_failures_and_counters_count_cycles() -> None:
    memory = DtcMemory()
    for n in range(3):
        memory.start_cycle()
        memory.fail(FL_LOST, {d.TIME_INTO_STOP: bytes((n,))})
        memory.fail(FL_LOST, {d.TIME_INTO_STOP: b"\xff"})  # again in the same cycle: one occurrence
        memory.end_cycle(set(memory.records))
    record = memory.records[FL_LOST]
    assert record.snapshot == {d.TIME_INTO_STOP: b"\x00"}
    assert (record.occurrences, record.aging) == (3, 0)


# --- the file ----------------------------------------------------------------------------------
def test_memory_survives_a_restart_and_a_damaged_file_is_set_aside(tmp_path: Path) -> None:
    path = tmp_path / "dtc.json"
    memory = DtcMemory(path)
    for _ in range(2):
        memory.start_cycle()
        memory.fail(FL_LOST, {d.VEHICLE_SPEED: b"\x01\x02"})
        memory.end_cycle(set(memory.records))
    assert memory.flush()
    again = DtcMemory(path)
    assert again.load_problem is None
    assert again.records == memory.records
    path.write_text('{"format": "abs-hil dtc memory", "version": 1, "dtcs": {"C0035-31": {"stat')
    damaged = DtcMemory(path)
    assert damaged.load_problem is not None and "damaged" in damaged.load_problem
    assert (tmp_path / "dtc.json.damaged").exists() and not path.exists()
    assert all(r.status == d.STATUS_AFTER_CLEAR for r in damaged.records.values())


WRITER = """
import sys
from abs_hil.contract import diagnostics as d
from abs_hil.nodes.dtc import DtcMemory
memory = DtcMemory(sys.argv[1])
for dtc in d.DTCS:
    for _ in range(dtc.confirm_cycles):
        memory.start_cycle()
        memory.fail(dtc.number, {d.TIME_INTO_STOP: bytes(4)})
        memory.end_cycle(set())
    memory.flush()
    print(dtc.code, flush=True)  # on the disk, confirmed
while True:  # keep writing: every kill lands in some write
    memory.start_cycle()
    memory.end_cycle(set())
"""


def test_sigkill_during_writes_loses_no_confirmed_dtc(tmp_path: Path) -> None:
    """Repeatedly: a writer confirms DTCs one by one and keeps rewriting its file; SIGKILL at
    a random moment; the file loads, and every DTC it said was on the disk is confirmed."""
    path = tmp_path / "dtc.json"
    kills = 0
    for delay_s in (0.0, 0.05, 0.15, 0.3, 0.6, 0.9):
        path.unlink(missing_ok=True)
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True)
        time.sleep(0.5 + delay_s)  # its start-up, then into the writes
        proc.send_signal(signal.SIGKILL)
        out, _ = proc.communicate()
        kills += 1
        confirmed = out.split()
        memory = DtcMemory(path)
        assert memory.load_problem is None, memory.load_problem
        for code in confirmed:
            assert memory.status_of(d.dtc_number(code)) & CDTC, f"{code} lost after SIGKILL at {delay_s} s"
        assert not list(tmp_path.glob("*.damaged"))
    assert kills == 6


#: A node telling the controller over udp_multicast to start and stop runs, 200 a second: each
#: start and stop is an operation cycle's edge, which the controller writes to its DTC file.
CYCLER = """
import sys, time
from abs_hil.contract import codec as c
from abs_hil.nodes.bus import BusSpec, open_bus
codec, bus = c.Codec(), open_bus(BusSpec("udp_multicast", sys.argv[1]))
for k in range(10**7):
    command = c.RUN_COMMANDS["stop" if k % 2 else "start"]
    bus.send(codec.encode("RunControl", {"Command": command, "RunId": 7, "CyclePeriod": 5000}))
    time.sleep(0.005)
"""


@needs_netns
def test_sigkill_of_the_controller_while_it_writes_its_dtc_file_loses_no_confirmed_dtc(tmp_path: Path) -> None:
    """Repeatedly: ``abs-hil controller --dtc-file`` over a file of confirmed DTCs, its runs
    started and stopped 200 times a second (a write of the file each time), SIGKILL at a
    moment after its start-up; the file loads, and every DTC confirmed before is confirmed."""
    path = tmp_path / "dtc.json"
    seeded = [dtc for dtc in d.DTCS if dtc.lamp][:4]
    written = 0
    for delay_s in (4.0, 4.4, 4.9, 5.5, 6.2, 7.0):
        path.unlink(missing_ok=True)
        memory = DtcMemory(path)
        for dtc in seeded:
            memory.start_cycle()
            memory.fail(dtc.number, {d.TIME_INTO_STOP: bytes(4)})
            memory.end_cycle(set())
        assert memory.flush()
        before = path.read_text()
        script = (
            f"{ABS_HIL} controller --interface udp_multicast --channel {GROUP} --dtc-file {path} & C=$!; "
            f"{sys.executable} -c '{CYCLER}' {GROUP} & S=$!; "
            f"sleep {delay_s}; kill -KILL $C; kill $S; wait"
        )
        in_netns(script, timeout=120)
        loaded = DtcMemory(path)
        assert loaded.load_problem is None, loaded.load_problem
        for dtc in seeded:
            assert loaded.status_of(dtc.number) & CDTC, f"{dtc.code} lost after SIGKILL at {delay_s} s"
        assert not list(tmp_path.glob("*.damaged"))
        assert not list(tmp_path.glob(".dtc.json.*.tmp"))  # a cut write's temporary file, removed on loading
        written += path.read_text() != before
    if not written:  # the controller never got to its writes before the kill
        pytest.skip(f"inconclusive: the controller wrote its DTC file in none of 6 runs of up to {delay_s} s")


# --- the server, through udsoncan ----------------------------------------------------------
@contextmanager
def served(spy: bool = False, **cfg: object) -> Iterator[tuple[ControllerService, can.BusABC]]:
    """A controller service serving on a fresh virtual channel, and a tester's bus on it (with
    ``spy``, also a bus that sees every frame, as ``service.spy``)."""
    spec = BusSpec("virtual", f"diag-{uuid.uuid4().hex[:8]}")
    config = ServiceConfig(**cfg)  # type: ignore[arg-type]
    codec = Codec(config.dbc)
    service = ControllerService(open_bus(spec, controller_filter_ids(config, codec)), config, codec)
    tester_bus = open_bus(spec, [config.diag_ids[1]])
    service.spy = open_bus(spec) if spy else None  # type: ignore[attr-defined]
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=service.serve, args=(stop, ready.set), daemon=True)
    thread.start()
    assert ready.wait(60.0)
    try:
        yield service, tester_bus
    finally:
        stop.set()
        thread.join(10.0)
        service.bus.shutdown()
        tester_bus.shutdown()
        if spy:
            service.spy.shutdown()  # type: ignore[attr-defined]


def test_every_service_through_udsoncan() -> None:
    with served() as (service, bus), UdsTester(bus, service.cfg.diag_ids, 2.0).session() as tester:
        assert tester.change_session("extended") == {"session": "extended", "p2_s": 0.05, "p2_star_s": 5.0}
        assert tester.tester_present() == {"tester_present": True}
        dids = tester.read_dids([d.VIN, d.SOFTWARE_VERSION, d.ACTIVE_SESSION, d.CONTROLLER_STATE, d.CYCLE_TIME])
        assert dids["F190"]["value"] == "ABSHILBENCH000001"
        assert dids["F186"]["value"] == d.SESSIONS["extended"]
        assert dids["D004"]["value"] == 0  # passive: no run
        assert dids["D007"]["value"][0] == 1000.0  # the control period [us]
        supported = tester.supported_dtcs()["dtcs"]  # 21 x 4 bytes: a multi-frame response
        assert [x["dtc"] for x in supported] == [x.code for x in d.DTCS]
        assert all(x["status"] == d.STATUS_AFTER_CLEAR for x in supported)
        assert tester.read_dtcs(0x2F)["dtcs"] == []
        assert tester.count_dtcs(0xFF)["count"] == len(d.DTCS)
        service.dtc_memory.start_cycle()  # a failure, as the monitor reports one
        service.dtc_memory.fail(FL_LOST, service._snapshot())
        found = tester.read_dtcs(0x2F)["dtcs"]
        assert [(x["dtc"], x["status"]) for x in found] == [("C0035-31", TF | TFTOC | PDTC | CDTC | TFSLC | WIR)]
        snap = tester.snapshot(FL_LOST)
        assert set(snap["snapshot"]) == {d.DID_BY_NUMBER[n].name for n in d.SNAPSHOT_DIDS}
        assert (snap["occurrences"], snap["aging"]) == (1, 0)
        assert tester.clear_dtcs(FL_LOST) == {"cleared": "C0035-31"}
        assert tester.read_dtcs(0xFF)["dtcs"][0]["status"] == d.STATUS_AFTER_CLEAR
        assert tester.clear_dtcs() == {"cleared": "all"}
        started = time.monotonic()
        assert tester.valve_test("start", 2)["status"] == "completed"  # answered after "pending"
        assert time.monotonic() - started >= 0.55  # three 0.2 s steps ran before the answer
        assert tester.valve_test("results", 2)["status"] == "completed"
        assert tester.reset("soft") == {"reset": "soft"}
        assert tester.read_dids([d.ACTIVE_SESSION])["F186"]["value"] == d.SESSIONS["default"]  # a reset ends it
    uds = service.summary()["diagnostics"]["uds"]
    assert uds["negative_responses"] == {"requestCorrectlyReceived-ResponsePending": 1}


def test_the_valve_test_cycles_the_wheels_valves_on_the_bus() -> None:
    """The routine's frames, as a bus log shows them: RR dumps, holds, applies; the rest apply."""
    with served(spy=True) as (service, bus):
        with UdsTester(bus, service.cfg.diag_ids, 2.0).session() as tester:
            tester.valve_test("start", 3)
        reader, modes = Codec(), []
        while (frame := service.spy.recv(0.0)) is not None:  # type: ignore[attr-defined]
            if frame.arbitration_id == reader.frame_id("ValveModeCommand"):
                decoded = reader.decode(frame)
                assert decoded is not None
                modes.append(c.command_valves(decoded))
    assert modes == [(0, 0, 0, DUMP), (0, 0, 0, HOLD), (0, 0, 0, APPLY), (0, 0, 0, APPLY)]


@pytest.mark.parametrize(
    ("request_bytes", "expected"),
    [
        (b"\x10", b"\x7f\x10\x13"),  # no sub-function
        (b"\x10\x03\x00", b"\x7f\x10\x13"),  # too long
        (b"\x10\x04", b"\x7f\x10\x12"),  # no such session
        (b"\x10\x02", b"\x7f\x10\x7e"),  # programming, from the default session
        (b"\x22\xf1", b"\x7f\x22\x13"),  # half a DID
        (b"\x22\x12\x34", b"\x7f\x22\x31"),  # unknown DID
        (b"\x19\x07\xff", b"\x7f\x19\x12"),  # unknown sub-function
        (b"\x19\x02", b"\x7f\x19\x13"),  # no mask
        (b"\x19\x04\x40\x35\x31", b"\x7f\x19\x13"),  # no record number
        (b"\x19\x04\x12\x34\x56\x01", b"\x7f\x19\x31"),  # no such DTC
        (b"\x19\x04\x40\x35\x31\x07", b"\x7f\x19\x31"),  # no such snapshot record
        (b"\x19\x06\x40\x35\x31\x09", b"\x7f\x19\x31"),  # no such extended record
        (b"\x14\xff\xff", b"\x7f\x14\x13"),
        (b"\x14\x12\x34\x56", b"\x7f\x14\x31"),  # no such group
        (b"\x31\x01\x02\x01\x00", b"\x7f\x31\x7f"),  # the routine outside the extended session
        (b"\x11\x02", b"\x7f\x11\x12"),  # key off-on reset: not supported
        (b"\x11", b"\x7f\x11\x13"),
        (b"\x3e\x01", b"\x7f\x3e\x12"),
        (b"\x27\x01", b"\x7f\x27\x11"),  # SecurityAccess: not supported
        (b"\x2e\xf1\x90\x00", b"\x7f\x2e\x11"),
        (b"\x3e\x80", None),  # suppressed positive response
        (b"", None),
    ],
)
def test_malformed_requests_get_negative_responses(request_bytes: bytes, expected: bytes | None) -> None:
    server = UdsServer(_StillEcu(), DtcMemory())
    assert server.handle(request_bytes, False, 0.0) == expected


@pytest.mark.parametrize(
    "request_bytes",
    [b"\x31\x01\x02\x01", b"\x31\x01\x02\x01\x04", b"\x31\x01\x02\x02\x00", b"\x31\x02\x02\x01", b"\x31\x04\x02\x01"],
)
def test_routine_refusals_in_the_extended_session(request_bytes: bytes) -> None:
    server = UdsServer(_StillEcu(), DtcMemory())
    server.handle(b"\x10\x03", False, 0.0)
    nrc = server.handle(request_bytes, False, 0.0)
    assert nrc is not None and nrc[:2] == b"\x7f\x31"
    expected = {b"\x31\x01\x02\x01": 0x13, b"\x31\x01\x02\x01\x04": 0x31, b"\x31\x01\x02\x02\x00": 0x31}
    assert nrc[2] == expected.get(request_bytes, 0x24 if request_bytes[1] == 2 else 0x12)


def test_no_routine_or_reset_while_a_run_brakes_and_functional_requests_stay_silent_on_refusal() -> None:
    ecu = _StillEcu(running=True)
    server = UdsServer(ecu, DtcMemory())
    server.handle(b"\x10\x03", False, 0.0)
    assert server.handle(b"\x31\x01\x02\x01\x00", False, 0.0) == b"\x7f\x31\x22"
    assert server.handle(b"\x11\x01", False, 0.0) == b"\x7f\x11\x22"
    assert server.handle(b"\x10\x02", False, 0.0) == b"\x7f\x10\x22"  # programming: no loader here
    assert server.handle(b"\x22\x12\x34", True, 0.0) is None  # out of range, functionally: silent
    assert server.handle(b"\x22\xf1\x90", True, 0.0)[:3] == b"\x62\xf1\x90"


def test_session_times_out_without_requests_and_tester_present_keeps_it() -> None:
    server = UdsServer(_StillEcu(), DtcMemory())
    server.handle(b"\x10\x03", False, 0.0)
    for t in (4.0, 8.0, 12.0):  # TesterPresent every 4 s: S3 (5 s) never runs out
        server.poll(t)
        assert server.handle(b"\x3e\x80", False, t) is None
        assert server.session == d.SESSIONS["extended"]
    server.poll(12.0 + d.S3_S + 0.01)
    assert server.session == d.SESSIONS["default"] and server.session_timeouts == 1


class _StillEcu:
    """An ECU at standstill (or braking) for the server alone."""

    def __init__(self, running: bool = False) -> None:
        self.running = running
        self.valves: list[tuple[int, int | None]] = []

    def run_in_progress(self) -> bool:
        return self.running

    def at_standstill(self) -> bool:
        return not self.running

    def data(self, session: int) -> dict:
        return {did.number: "x" if did.layout.startswith("ascii") else (0,) * len(did.layout[1:]) for did in d.DIDS}

    def valve_test(self, wheel: int, mode: int | None) -> None:
        self.valves.append((wheel, mode))

    def reset(self, kind: int) -> None:
        pass


def test_a_did_outside_the_table_reaches_the_ecu_and_its_refusal_is_one_line() -> None:
    with served() as (service, bus):
        tester = UdsTester(bus, service.cfg.diag_ids, 2.0)
        with pytest.raises(DiagError, match=r"^negative response: requestOutOfRange \(0x31\)$"), tester.session():
            tester.read_dids([0x1234])
        with pytest.raises(DiagError, match="at most one DID outside"), tester.session():
            tester.read_dids([0x1234, 0x1235])
    assert service.uds.negative == {0x31: 1}  # the first went to the ECU, the second never left


def test_diag_without_a_server_is_one_line_and_exit_1() -> None:
    from abs_hil.cli import main

    spec = f"diag-none-{uuid.uuid4().hex[:6]}"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "abs_hil",
            "diag",
            "--interface",
            "virtual",
            "--channel",
            spec,
            "--timeout",
            "0.3",
            "read-dtc",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0 and "no response on 0x7e8 within 0.3 s" in proc.stderr
    assert main(["diag", "--interface", "virtual", "--channel", spec, "snapshot", "X9999"]) == 2


# --- DTCs from a fault in a run -------------------------------------------------------------
def _run(tmp_path: Path, dtc_file: Path, *extra: str) -> dict:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "abs_hil",
            "run",
            "--scenario",
            "high_mu",
            "--format",
            "json",
            "--dtc-file",
            str(dtc_file),
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert out.returncode in (0, 1), out.stderr
    return json.loads(out.stdout)


@pytest.mark.slow
def test_a_wheel_sensor_fault_in_a_realtime_run_sets_its_dtc_then_clear_then_a_clean_run_sets_none(
    tmp_path: Path,
) -> None:
    dtc_file = tmp_path / "dtc.json"
    fault = "faults=[{t_s: 0.5, sensor: FR, kind: dropout}]"
    summary = _run(tmp_path, dtc_file, "--mode", "realtime", "--set", fault)
    dtcs = summary["controller_node"]["diagnostics"]["dtcs"]
    lost = d.DTC_BY_FAULT["wheel_FR_signal_lost"]
    assert dtcs.get(lost.code, 0) & (TF | PDTC | TFSLC), dtcs
    others = [code for code, status in dtcs.items() if code.startswith(("C0035", "C0045", "C0050")) and status & 0x2F]
    assert others == [], dtcs
    memory = DtcMemory(dtc_file)
    speeds = d.DID_BY_NUMBER[d.WHEEL_SPEEDS].decode(memory.records[lost.number].snapshot[d.WHEEL_SPEEDS])
    assert speeds[1] == 0.0 and min(speeds[0], speeds[2], speeds[3]) > 10.0, speeds  # FR reads 0, the rest roll
    with served(dtc_file=str(dtc_file)) as (service, bus), UdsTester(bus, service.cfg.diag_ids, 2.0).session() as t:
        t.clear_dtcs()
        assert {x["status"] for x in t.supported_dtcs()["dtcs"]} == {d.STATUS_AFTER_CLEAR}
    clean = _run(tmp_path, dtc_file)  # lockstep: no host stall can fail it
    set_now = {code: s for code, s in clean["controller_node"]["diagnostics"]["dtcs"].items() if s & 0x2F}
    assert set_now == {}


def test_a_tester_flooding_during_a_lockstep_stop_changes_none_of_it_and_is_served_once_a_task_period() -> None:
    """A tester asking ReadDataByIdentifier as fast as it is answered, on the stop's own bus:
    the stop is the same to the bit as without it, every cycle answered; during the run the
    server took at most one request a ``TASK_PERIOD_S`` of wall time."""

    def stop(channel: str | None = None) -> tuple[dict, float]:
        cfg = ServiceConfig(controller=controller_config(RunConfig(), default_gains(scenario("low_mu"), "smc-ndob")))
        began = time.monotonic()
        outcome = run_in_process(scenario("low_mu"), cfg, PlantNodeConfig(), threading.Event(), channel)
        assert outcome.ok, outcome.failures
        return outcome.summary, time.monotonic() - began

    plain, _ = stop()
    channel, done, answered = f"diag-flood-{uuid.uuid4().hex[:8]}", threading.Event(), [0]

    def flood() -> None:
        tester = UdsTester(open_bus(BusSpec("virtual", channel), [d.RESPONSE_ID]), ServiceConfig().diag_ids, 0.5)
        while not done.is_set():
            try:
                with tester.session():
                    while not done.is_set():
                        tester.read_dids([d.VEHICLE_SPEED, d.WHEEL_SPEEDS, d.CONTROLLER_STATE])
                        answered[0] += 1
            except DiagError:  # the controller not up yet, or gone
                time.sleep(0.01)

    thread = threading.Thread(target=flood, daemon=True)
    thread.start()
    try:
        flooded, wall_s = stop(channel)
    finally:
        done.set()
        thread.join(5.0)
    for key in ("bd_m", "ise", "iaca_nm", "stop_time_s", "wheel_lock"):
        assert flooded[key] == plain[key], key
    assert flooded["plant"]["missing_commands"] == 0
    node = flooded["controller_node"]
    assert node["cycles"] == flooded["plant"]["steps"] + 1
    in_run = node["diagnostics"]["uds"]["requests_in_run"]
    assert in_run <= wall_s / TASK_PERIOD_S + 1, (in_run, wall_s)
    if in_run == 0:
        pytest.skip(f"inconclusive: the tester was answered {answered[0]} times, none during the stop")


def test_dtc_file_writes_do_not_block_the_caller(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """The loop only hands the text over: a slow disk holds the writer thread, not ``fail``."""
    gate = threading.Event()
    real = dtc_module.write_atomically

    def slow(path: Path, text: str) -> None:
        gate.wait(5.0)
        real(path, text)

    monkeypatch.setattr(dtc_module, "write_atomically", slow)
    memory = DtcMemory(tmp_path / "dtc.json")
    began = time.perf_counter()
    memory.start_cycle()
    memory.fail(FL_LOST, {})
    handed_s = time.perf_counter() - began
    assert not memory.flush(0.05)  # still held
    gate.set()
    assert memory.flush(5.0)
    assert json.loads((tmp_path / "dtc.json").read_text())["dtcs"]["C0035-31"]["status"] & TF
    assert handed_s < 5.0  # did not wait for the gate
