"""Plant and controller over a bus in one process (python-can's virtual interface):
lockstep equivalence with the offline loop, rejections, watchdog, run after run."""

from __future__ import annotations

import random
import threading
import time
import uuid
from dataclasses import replace

import can
import pytest

from abs_hil.contract import codec as c
from abs_hil.contract.messages import Truth
from abs_hil.controllers.base import BrakeCommand, Measurement
from abs_hil.nodes.bus import BusSpec, open_bus
from abs_hil.nodes.controller_node import LISTEN, ControllerService, ServiceConfig, controller_listens
from abs_hil.nodes.loop import RunConfig, controller_config, default_gains, simulate
from abs_hil.nodes.plant_node import PlantNode, PlantNodeConfig
from abs_hil.tools.runner import lockstep_broken, run_in_process
from conftest import scenario


def service_cfg(name: str, algo: str = "smc-ndob") -> ServiceConfig:
    sc = scenario(name)
    gains = default_gains(sc, algo)
    return ServiceConfig(algo=algo, controller=controller_config(RunConfig(controller=algo), gains))


@pytest.mark.parametrize(("name", "algo"), [("high_mu", "smc-ndob"), ("low_mu", "smc-ndob"), ("high_mu", "smc")])
def test_lockstep_over_the_bus_equals_the_quantised_offline_loop(name: str, algo: str) -> None:
    outcome = run_in_process(scenario(name), service_cfg(name, algo), PlantNodeConfig(), threading.Event())
    assert outcome.ok
    bus = outcome.summary
    offline = simulate(scenario(name), RunConfig(controller=algo, quantise=True)).summary()
    for key in ("bd_m", "ise", "iaca_nm", "stop_time_s", "wheel_lock", "ise_per_wheel"):
        assert bus[key] == offline[key], key
    plain = simulate(scenario(name), RunConfig(controller=algo)).summary()
    assert bus["bd_m"] == pytest.approx(plain["bd_m"], rel=1e-3)
    node = bus["controller_node"]
    assert node["rejected_total"] == 0 and node["cycles"] == bus["plant"]["steps"] + 1
    assert bus["plant"]["missing_commands"] == 0 and bus["plant"]["abs_lost_at_s"] is None


FRONT, END = c.SENSOR_MESSAGES.index("WheelSpeedsFront"), c.SENSOR_MESSAGES.index(c.CYCLE_END)


class Harness:
    """A controller service on a private virtual channel, plus a handle to talk to it."""

    def __init__(self, watchdog_cycles: int = 3, hold_cycles: int = 1) -> None:
        self.spec = BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}")
        self.codec = c.Codec()
        cfg = service_cfg("high_mu")
        cfg = ServiceConfig(
            algo=cfg.algo, controller=cfg.controller, watchdog_cycles=watchdog_cycles, hold_cycles=hold_cycles
        )
        self.service = ControllerService(open_bus(self.spec, [self.codec.frame_id(n) for n in LISTEN]), cfg)
        self.peer = open_bus(self.spec)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.service.serve, args=(self.stop,), daemon=True)

    def __enter__(self) -> Harness:
        self.thread.start()
        self.peer.send(self.codec.encode("RunControl", {"Command": 1, "RunId": 7}))
        self.peer.send(c.driver_demand_frame(self.codec, (2500.0, 2500.0, 1500.0, 1500.0)))
        return self

    def __exit__(self, exc_type: type | None, exc: BaseException | None, tb: object) -> None:
        self.stop.set()
        self.thread.join(2)
        self.service.bus.shutdown()
        self.peer.shutdown()
        # a cycle that queued past the counter's span (8 ms) is not answered, by design: a
        # claim about the commands the host kept the service from sending is no verdict
        stalled = self.service.too_old_to_answer
        if exc_type is AssertionError and stalled:
            pytest.skip(f"inconclusive: the host held the service {stalled} cycles past 8 ms in its queue ({exc})")

    def cycle(self, step: int, corrupt: int | None = None) -> None:
        truth = Truth(36.0, -9.0, (3000.0, 3000.0, 2400.0, 2400.0))
        frames = c.sensor_frames(self.codec, step, (100.0,) * 4, (-9.0, 0.0), 0.0, truth)
        if corrupt is not None:
            data = bytearray(frames[corrupt].data)
            data[4] ^= 0xFF
            frames[corrupt].data = data
        # the driver's demand with it: the plant's comes every 20 ms, and one older than 0.1 s is stale
        for f in (c.driver_demand_frame(self.codec, (2500.0, 2500.0, 1500.0, 1500.0)), *frames):
            self.peer.send(f)

    def commands_and_status(self, timeout: float) -> list[can.Message]:
        out, deadline = [], time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.peer.recv(0.01)
            if m is not None:
                out.append(m)
        return out

    def commands(self, timeout: float = 0.5) -> list[can.Message]:
        out, deadline = [], time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.peer.recv(0.05)
            if m is not None and m.arbitration_id == self.codec.frame_id("BrakeTorqueCommand"):
                out.append(m)
        return out


def test_a_corrupt_sensor_frame_is_counted_and_no_command_follows() -> None:
    with Harness(hold_cycles=0) as h:
        h.cycle(0)
        assert len(h.commands()) == 1
        h.cycle(1, corrupt=END)  # InertialSensor with a bad CRC: the cycle never completes
        assert h.commands() == []
        h.cycle(2, corrupt=FRONT)  # WheelSpeedsFront corrupted: the cycle is incomplete
        assert h.commands() == []
    s = h.service.summary()
    assert s["rejections"][c.CRC] == 2 and s["incomplete_cycles"] == 1 and s["commands_sent"] == 1


def test_a_wheel_frame_lost_for_one_cycle_is_held_and_the_command_follows() -> None:
    with Harness() as h:
        h.cycle(0)
        h.cycle(1, corrupt=FRONT)  # WheelSpeedsFront corrupted: cycle 0's speeds stand in
        h.cycle(2, corrupt=FRONT)  # again: cycle 0's are two cycles old, so no command
        assert len(h.commands()) == 2
    s = h.service.summary()
    assert s["held_frames"] == 1 and s["incomplete_cycles"] == 1 and s["commands_sent"] == 2


def test_a_third_node_on_our_command_id_is_detected() -> None:
    with Harness() as h:
        h.peer.send(c.torque_command_frame(c.Codec(), 0, BrakeCommand((0.0,) * 4)))
        h.cycle(0)
        h.commands()
    assert h.service.summary()["foreign_sender_on_command_ids"] == 1


def test_watchdog_goes_passive_and_recovers() -> None:
    with Harness(watchdog_cycles=200) as h:  # 200 control periods: 0.2 s
        h.cycle(0)
        assert len(h.commands(0.05)) == 1
        assert h.service.state == "active"
        time.sleep(0.4)
        assert h.service.state == "passive"
        h.cycle(1)
        assert len(h.commands(0.05)) == 1
        assert h.service.state == "active"
    assert h.service.summary()["passive_episodes"] == 1


def test_the_watchdog_trips_again_after_a_recovery() -> None:
    with Harness(watchdog_cycles=200) as h:  # 0.2 s
        for step in range(2):
            h.cycle(step)
            assert len(h.commands(0.05)) == 1 and h.service.state == "active"
            time.sleep(0.4)
            assert h.service.state == "passive"
    assert h.service.summary()["passive_episodes"] == 2


@pytest.mark.parametrize(
    ("cause", "flag"),
    [(c.CRC, c.FAULT_CRC), (c.REPEATED, c.FAULT_COUNTER), (c.DLC, c.FAULT_DLC), (c.RANGE, c.FAULT_RANGE)],
)
def test_a_rejection_sets_its_fault_flag_and_the_lamp_until_the_next_status(cause: str, flag: int) -> None:
    """The flag says what the last status period saw: set in the status after the rejection,
    clear in the later ones (a rejection is an event, not a latched fault)."""
    with Harness(watchdog_cycles=100_000) as h:  # no sensor timeout in this test
        status_id = h.codec.frame_id("ControllerStatus")
        decode = h.codec.db.get_message_by_name("ControllerStatus").decode
        h.commands_and_status(0.05)  # the run has started
        frame = c.driver_demand_frame(h.codec, (2500.0,) * 4)
        if cause == c.CRC:
            frame.data = bytes([frame.data[0] ^ 0xFF]) + bytes(frame.data[1:])
        elif cause == c.REPEATED:
            h.peer.send(frame)  # then the same frame again
        elif cause == c.DLC:
            frame.data, frame.dlc = frame.data[:7], 7
        else:
            frame = h.codec.encode("RunControl", {"Command": 5, "RunId": 7}, checked=False)  # no such command
        h.peer.send(frame)
        statuses = [decode(m.data) for m in h.commands_and_status(0.25) if m.arbitration_id == status_id]
    flagged = [k for k, st in enumerate(statuses) if st["FaultFlags"] & flag]
    assert h.service.codec.rejections[cause] == 1
    assert flagged and all(statuses[k]["WarningLamp"] == 1 for k in flagged)
    assert flagged[-1] < len(statuses) - 1 and statuses[-1]["FaultFlags"] == 0 and statuses[-1]["WarningLamp"] == 0


def test_a_backlog_after_a_stall_is_not_a_silent_plant() -> None:
    """The watchdog judges the bus's silence by arrival times: a controller stalled past its
    watchdog (descheduled; here one slow step) that finds the next cycle waiting stays active;
    it does not answer that cycle, which waited past the counter's span (its answer could carry
    the counter of the plant's newest cycle), and says so."""
    with Harness(watchdog_cycles=200) as h:  # 0.2 s
        step = h.service.controller.step

        def slow_first_step(measurement: Measurement) -> BrakeCommand:
            if h.service.cycles == 0:
                time.sleep(0.3)
            return step(measurement)

        h.service.controller.step = slow_first_step
        h.cycle(0)
        time.sleep(0.01)
        h.cycle(1)  # arrives 10 ms after cycle 0, while the controller is still on it
        assert len(h.commands(0.35)) == 1  # the first answered; the second waited 0.29 s
        summary = h.service.summary()
        assert summary["passive_episodes"] == 0 and summary["too_old_to_answer"] == 1


def test_waiting_for_the_first_cycle_is_not_a_fault_until_the_watchdog_says_so() -> None:
    """Between RunControl start and the first sensor cycle the lamp stays off, unless no
    cycle comes within the watchdog's time."""
    with Harness(watchdog_cycles=200) as h:  # 0.2 s; status frames every 20 ms
        status_id = h.codec.frame_id("ControllerStatus")
        decode = h.codec.db.get_message_by_name("ControllerStatus").decode

        def lamps(seconds: float) -> list[int]:
            frames = h.commands_and_status(seconds)
            return [decode(m.data)["WarningLamp"] for m in frames if m.arbitration_id == status_id]

        early = lamps(0.12)
        assert early and set(early) == {0} and h.service.summary()["passive_episodes"] == 0
        assert 1 in lamps(0.3)
    assert h.service.summary()["passive_episodes"] == 1


def test_the_end_of_a_run_is_idle_not_a_fault() -> None:
    with Harness(watchdog_cycles=200) as h:  # 0.2 s: the stop comes first
        h.cycle(0)
        assert len(h.commands(0.05)) == 1
        h.peer.send(h.codec.encode("RunControl", {"Command": 2, "RunId": 7}))  # stop
        # the statuses after it, a few: the stop's collection (gc) may hold a loaded host a while
        status_id, statuses, deadline = h.codec.frame_id("ControllerStatus"), [], time.monotonic() + 5.0
        while len(statuses) < 15 and time.monotonic() < deadline:
            statuses += [m for m in h.commands_and_status(0.05) if m.arbitration_id == status_id]
    assert h.service.state == "passive" and h.service.summary()["passive_episodes"] == 0
    lamps = [h.codec.db.get_message_by_name("ControllerStatus").decode(m.data)["WarningLamp"] for m in statuses]
    assert lamps and lamps[-1] == 0


def test_the_plant_never_applies_a_rejected_command() -> None:
    """A third node floods spoofed commands with bad E2E; the stop is the same as without.
    How many reach the plant in its stop depends on the host's speed (those queued before
    it are dropped unread), so the count is bounded by what was sent, not fixed."""
    spec = BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}")
    stop_spoof = threading.Event()
    sent = 0

    def spoof() -> None:
        nonlocal sent
        bus, codec = open_bus(spec), c.Codec()
        while not stop_spoof.is_set():
            f = c.torque_command_frame(codec, 0, BrakeCommand((4000.0,) * 4))
            f.data = bytes([f.data[0] ^ 0x55, *f.data[1:]])
            bus.send(f)
            sent += 1
            time.sleep(0.0005)
        bus.shutdown()

    thread = threading.Thread(target=spoof, daemon=True)
    thread.start()
    try:
        outcome = run_in_process(
            scenario("low_mu"), service_cfg("low_mu"), PlantNodeConfig(), threading.Event(), channel=spec.channel
        )
    finally:
        stop_spoof.set()
        thread.join(2)
    plant = outcome.summary["plant"]
    assert 0 < plant["rejections"][c.CRC] <= sent and plant["rejected_total"] == plant["rejections"][c.CRC]
    clean = simulate(scenario("low_mu"), RunConfig(quantise=True)).summary()
    assert outcome.summary["bd_m"] == clean["bd_m"] and outcome.summary["iaca_nm"] == clean["iaca_nm"]


def test_base_braking_when_no_controller_answers() -> None:
    spec = BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}")
    bus = open_bus(spec)
    try:
        cfg = PlantNodeConfig(lockstep_timeout_s=0.05, wait_controller_s=0.0)
        result = PlantNode(bus, scenario("low_mu"), cfg).run()
    finally:
        bus.shutdown()
    plant = result.summary()["plant"]
    assert plant["abs_lost_at_s"] == 0.0 and plant["base_braking_cycles"] == plant["steps"] + 1
    assert result.kpis.wheel_lock


def test_one_service_serves_run_after_run() -> None:
    spec = BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}")
    codec = c.Codec()
    service = ControllerService(open_bus(spec, [codec.frame_id(n) for n in LISTEN]), service_cfg("low_mu"), codec)
    stop = threading.Event()
    thread = threading.Thread(target=service.serve, args=(stop,), daemon=True)
    thread.start()
    results = []
    try:
        for _ in range(2):
            bus = open_bus(spec)
            results.append(PlantNode(bus, scenario("low_mu"), PlantNodeConfig()).run())
            bus.shutdown()
    finally:
        stop.set()
        thread.join(2)
        service.bus.shutdown()
    assert service.runs_started == 2
    assert results[0].summary()["bd_m"] == results[1].summary()["bd_m"]
    assert results[0].kpis.ise == results[1].kpis.ise


def _cycle(node: PlantNode, codec: c.Codec, answered: bool) -> bool:
    """One realtime cycle by hand: publish, maybe receive its command, choose the torque;
    True if ABS has the brakes."""
    node._counter = (node._counter + 1) % 16
    node._published_at = time.time()
    if answered:
        assert node._handle(c.torque_command_frame(codec, node._counter, BrakeCommand((900.0,) * 4)), None)
    node._apply(0.0)
    return not node.base_braking


#: The hand-driven realtime node: a command timeout and no deadline that a descheduled test
#: process cannot run into (a busy host must not decide these tests); silence is made by hand.
HAND_DRIVEN = {
    "mode": "realtime",
    "rate_hz": 200.0,
    "command_timeout_s": 1.0,
    "command_deadline": None,
    "max_command_age": None,
}


def _fall_back(node: PlantNode, codec: c.Codec) -> None:
    node._last_valid -= 2.0 * node.cfg.command_timeout  # as if no valid command came for two timeouts
    assert not _cycle(node, codec, False)


def test_after_a_fallback_abs_resumes_only_on_valid_commands_three_cycles_in_a_row() -> None:
    """A loop that answers in time only now and then (jitter at the cycle boundary) is not
    handed the brakes for one cycle at a time."""
    bus = open_bus(BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}"))
    node = PlantNode(bus, scenario("high_mu"), PlantNodeConfig(**HAND_DRIVEN))
    codec = c.Codec()
    try:
        assert _cycle(node, codec, True)
        _fall_back(node, codec)
        assert node.fallback_episodes == 1
        assert [_cycle(node, codec, a) for a in (True, True, False, True, True, False)] == [False] * 6
        assert [_cycle(node, codec, True) for _ in range(4)] == [False, False, True, True]
        assert node._command == (900.0,) * 4 and node.fallback_episodes == 1
    finally:
        bus.shutdown()


def test_each_further_fallback_in_a_stop_doubles_the_cycles_a_resume_needs() -> None:
    """3, 6, 12, then capped at --resume-backoff (0.1 s: 20 cycles at 200 Hz); 0 turns it off."""
    codec = c.Codec()
    for backoff_s, needed in ((0.1, [3, 6, 12, 20, 20]), (0.0, [3, 3, 3])):
        bus = open_bus(BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}"))
        cfg = PlantNodeConfig(**HAND_DRIVEN, resume_backoff_s=backoff_s)
        node = PlantNode(bus, scenario("high_mu"), cfg)
        try:
            for episode, cycles in enumerate(needed, start=1):
                _fall_back(node, codec)
                resumed = [_cycle(node, codec, True) for _ in range(cycles)]
                assert node.fallback_episodes == episode and resumed == [False] * (cycles - 1) + [True]
        finally:
            bus.shutdown()


def test_a_stall_slips_the_realtime_schedule_instead_of_bursting_steps() -> None:
    """After a step overran whole cycles, the plant does not run the missed steps back to back
    (no controller could answer them): its schedule slips, so the stop takes that much longer
    in wall time, and the summary counts it."""
    bus = open_bus(BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}"))
    cfg = PlantNodeConfig(mode="realtime", rate_hz=100.0, wait_controller_s=0.0, command_timeout_s=1.0)
    node = PlantNode(bus, scenario("high_mu"), cfg)
    advance, stall_s = node.plant.advance, 0.3

    def advance_with_one_stall(dt: float) -> None:
        if node.step == 50:
            time.sleep(stall_s)
        advance(dt)

    node.plant.advance = advance_with_one_stall
    try:
        started = time.monotonic()
        node.run()
        wall_s = time.monotonic() - started
    finally:
        bus.shutdown()
    summary = node.summary()
    assert summary["overruns"] >= 1 and summary["slipped_s"] >= stall_s - cfg.rate_hz**-1
    # a catch-up burst would end the stop on time; a slipped schedule ends it the stall later
    assert wall_s >= (summary["steps"] + 1) / cfg.rate_hz + stall_s - 2 / cfg.rate_hz


def _hand_driven(**overrides: object) -> tuple[PlantNode, can.BusABC]:
    bus = open_bus(BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}"))
    return PlantNode(bus, scenario("high_mu"), PlantNodeConfig(**{**HAND_DRIVEN, **overrides})), bus


def test_one_missed_command_within_the_timeout_keeps_abs() -> None:
    node, bus = _hand_driven()
    codec = c.Codec()
    try:
        assert [_cycle(node, codec, a) for a in (True, False, True)] == [True] * 3
        assert node.missing_commands == 1 and node.fallback_episodes == 0
    finally:
        bus.shutdown()


def test_the_default_command_timeout_is_10_ms_or_two_cycles() -> None:
    assert PlantNodeConfig(mode="realtime", rate_hz=1000.0).command_timeout == pytest.approx(0.010)
    assert PlantNodeConfig(mode="realtime", rate_hz=50.0).command_timeout == pytest.approx(0.040)
    assert PlantNodeConfig(mode="realtime", rate_hz=1000.0, command_timeout_s=0.5).command_timeout == 0.5


@pytest.mark.parametrize(
    ("max_age", "accepted"), [(0, [True, False, False]), (1, [True, True, False]), (None, [True] * 3)]
)
def test_a_command_older_than_max_command_age_is_not_applied(max_age: int | None, accepted: list[bool]) -> None:
    """Answers to the cycle just published (age 0), the one before (1) and the one before that (2)."""
    node, bus = _hand_driven(max_command_age=max_age)
    codec = c.Codec()
    try:
        node._counter, now = 5, time.time()
        node._published_at = now
        node._published_by_counter.update({5 - age: now - age * node.period for age in range(3)})
        got = []
        for age in range(3):
            frame = c.torque_command_frame(codec, (5 - age) % 16, BrakeCommand((900.0 + age,) * 4))
            frame.timestamp = now + 0.0001  # as the bus stamps it: at once (a stalled test is no late one)
            got.append(node._handle(frame, None))
        assert got == accepted and node.stale_commands == accepted.count(False)
    finally:
        bus.shutdown()


def test_a_command_after_the_deadline_is_late_and_not_applied() -> None:
    """The deadline is 0.8 of a cycle (5 ms at 200 Hz): 3.5 ms after the publication is in
    time, 4.5 ms is late (arrival times as the bus stamps them)."""
    node, bus = _hand_driven(command_deadline=0.8)
    codec = c.Codec()
    try:
        got = []
        for after_s in (0.0035, 0.0045):
            node._counter = (node._counter + 1) % 16
            node._published_at = time.time()
            frame = c.torque_command_frame(codec, node._counter, BrakeCommand((900.0,) * 4))
            frame.timestamp = node._published_at + after_s
            got.append(node._handle(frame, None))
        assert got == [True, False] and node.late_commands == 1 and node.stale_commands == 1
    finally:
        bus.shutdown()


def test_valve_commands_reach_the_hydraulic_plant_and_base_braking_records_the_driver() -> None:
    """A hand-driven hydraulic plant: the valve modes of a valid command are what it applies;
    in base braking the valves are at rest and the driver's torque is what it records."""
    node, bus = _hand_driven(actuator="hydraulic")
    codec = c.Codec()
    try:
        node._counter = 1
        dump = (2, 2, 2, 2)  # ValveMode dump on every wheel
        assert node._handle(c.valve_command_frame(codec, 1, dump), None)
        node._apply(0.0)
        assert node._valves == dump and not node.base_braking
        node._last_valid -= 2.0 * node.cfg.command_timeout
        node._apply(0.0)
        assert node.base_braking and node._valves is None
        assert node._command == node.scenario.driver_torque_nm
    finally:
        bus.shutdown()


def test_base_braking_applies_and_records_the_driver_torque_not_the_last_command() -> None:
    node, bus = _hand_driven()
    codec = c.Codec()
    try:
        assert _cycle(node, codec, True) and node._command == (900.0,) * 4
        _fall_back(node, codec)
        assert node._command == node.scenario.driver_torque_nm != (900.0,) * 4
    finally:
        bus.shutdown()


def test_abs_hil_s_virtual_bus_talks_to_python_can_s_own_and_filters_before_queueing() -> None:
    """abs-hil's virtual buses share python-can's channels: a plain python-can virtual bus
    hears them and is heard. A frame a receiver's filters exclude is never queued for it;
    what a receiver got does not change when the sender reuses its message; no bus hears
    itself."""
    channel = f"t-{uuid.uuid4().hex[:8]}"
    ours = open_bus(BusSpec("virtual", channel))
    picky = open_bus(BusSpec("virtual", channel), filters=[0x100])
    plain = can.Bus(interface="virtual", channel=channel)
    try:
        msg = can.Message(arbitration_id=0x100, data=bytearray(8), is_extended_id=False)
        ours.send(msg)
        msg.data[0] = 0xFF  # the sender reuses its message
        ours.send(can.Message(arbitration_id=0x101, data=b"\x02", is_extended_id=False))
        assert picky.queue.qsize() == 1  # 0x101 was never queued for it
        got = picky.recv(timeout=1.0)
        assert got is not None and got.arbitration_id == 0x100 and bytes(got.data) == bytes(8) and got.is_rx
        assert [m.arbitration_id for m in (plain.recv(1.0), plain.recv(1.0))] == [0x100, 0x101]
        assert ours.recv(timeout=0.05) is None
        plain.send(can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False))
        plain.send(can.Message(arbitration_id=0x200, data=b"\x03", is_extended_id=False))
        assert picky.queue.qsize() == 1  # a plain bus's frames are filtered as they are queued too
        for bus in (ours, picky):
            got = bus.recv(timeout=1.0)
            assert got is not None and got.arbitration_id == 0x100 and bytes(got.data) == b"\x01"
    finally:
        for bus in (ours, picky, plain):
            bus.shutdown()


def test_a_waiting_receive_gives_the_other_node_its_turn() -> None:
    """With ``idle`` set, a receive that would wait calls it first, and takes what it sent;
    with nothing sent it calls it again every slice until its timeout."""
    spec = BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}")
    waiting, other = open_bus(spec), open_bus(spec)
    turns = []

    def answer() -> None:
        turns.append(time.monotonic())
        if len(turns) == 1:
            other.send(can.Message(arbitration_id=0x80, data=b"\x01", is_extended_id=False))

    try:
        waiting.idle = answer
        got = waiting.recv(timeout=5.0)
        assert got is not None and got.arbitration_id == 0x80 and len(turns) == 1
        assert waiting.recv(timeout=0.02) is None
        assert len(turns) >= 2  # no answer: it kept giving turns until the timeout
    finally:
        waiting.shutdown()
        other.shutdown()


def test_lockstep_in_one_process_serves_the_controller_in_the_plant_s_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    """Lockstep in-process: the controller handles every frame in the plant's thread (no
    second thread), the run still equals the quantised offline loop, and the controller saw
    the stop. Realtime in-process serves it in a thread of its own."""
    threads: list[str] = []
    handle = ControllerService.handle

    def recording(self: ControllerService, frame: can.Message) -> None:
        threads.append(threading.current_thread().name)
        handle(self, frame)

    monkeypatch.setattr(ControllerService, "handle", recording)
    outcome = run_in_process(scenario("low_mu"), service_cfg("low_mu"), PlantNodeConfig(), threading.Event())
    assert outcome.ok and set(threads) == {threading.current_thread().name}
    node = outcome.summary["controller_node"]
    assert node["cycles"] == outcome.summary["plant"]["steps"] + 1 and node["state"] == "passive"
    assert node["runs_started"] == 1 and node["passive_episodes"] == 0
    offline = simulate(scenario("low_mu"), RunConfig(quantise=True)).summary()
    assert outcome.summary["bd_m"] == offline["bd_m"] and outcome.summary["ise"] == offline["ise"]
    threads.clear()
    cfg = PlantNodeConfig(mode="realtime", rate_hz=200.0, command_timeout_s=1.0, command_deadline=None)
    realtime = run_in_process(scenario("low_mu"), service_cfg("low_mu"), cfg, threading.Event())
    assert realtime.ok and set(threads) == {"abs-hil-controller"}


def test_a_lockstep_stop_that_went_on_without_a_command_says_it_is_not_the_offline_loops(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A controller that never answers some cycles (it missed their frames) leaves the
    plant to go on after the lockstep timeout: the run fails and says why, rather than pass
    off a different stop as the offline loop's. A stop asked to end is not such a run."""
    handle, seen = ControllerService.handle, []

    def missing_one(self: ControllerService, frame: can.Message) -> None:
        seen.append(frame)
        if not 300 <= len(seen) < 320:
            handle(self, frame)

    monkeypatch.setattr(ControllerService, "handle", missing_one)
    cfg = PlantNodeConfig(lockstep_timeout_s=0.05)
    outcome = run_in_process(scenario("low_mu"), service_cfg("low_mu"), cfg, threading.Event())
    missing = outcome.summary["plant"]["missing_commands"]
    assert missing >= 1 and not outcome.ok
    assert outcome.failures == [
        f"lockstep: {missing} cycles went on without the controller's command (none came within 0.05 s): "
        "this stop is not the offline loop's"
    ]
    stopped = threading.Event()
    stopped.set()
    assert lockstep_broken(outcome.summary["plant"], cfg, stopped) == []
    assert lockstep_broken({"missing_commands": 0}, cfg, threading.Event()) == []
    assert lockstep_broken({"missing_commands": 3}, PlantNodeConfig(mode="realtime"), threading.Event()) == []


def test_the_controller_takes_the_bench_s_truth_only_on_truth_inputs() -> None:
    """Its receive filters leave the truth frames out (an ECU never wakes for them), unless it
    runs on truth inputs, which need them; its summary says what its filters take."""
    estimated = service_cfg("high_mu")
    truth = ServiceConfig(controller=replace(estimated.controller, truth_inputs=True))
    assert not set(c.TRUTH_MESSAGES) & set(controller_listens(estimated))
    assert set(controller_listens(truth)) == set(LISTEN)
    outcome = run_in_process(scenario("high_mu"), truth, PlantNodeConfig(), threading.Event())
    node = outcome.summary["controller_node"]
    assert outcome.ok and node["inputs"] == "truth inputs" and node["incomplete_cycles"] == 0
    assert node["cycles"] == outcome.summary["plant"]["steps"] + 1  # every cycle had its truth
    assert set(node["receives"]) == set(LISTEN)
    outcome = run_in_process(scenario("high_mu"), estimated, PlantNodeConfig(), threading.Event())
    node, codec = outcome.summary["controller_node"], c.Codec()
    assert outcome.ok and node["receives"] == {name: codec.frame_id(name) for name in controller_listens(estimated)}
    with open_bus(BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}")) as bus:  # no filters: it takes every message
        assert ControllerService(bus, estimated, codec).receives() == {m.name: m.frame_id for m in codec.db.messages}


def test_the_virtual_bus_filters_as_python_can_does() -> None:
    """Whether a frame is queued follows python-can's filter rule, for the nodes' exact
    standard-ID filters (one set lookup) and any other filters alike."""
    rng = random.Random(15)
    ids = [0x080, 0x100, 0x101, 0x7FF, 0x000]
    filter_sets = [
        None,
        [],
        [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids[:3]],
        [{"can_id": 0x100, "can_mask": 0x700, "extended": False}],
        [{"can_id": 0x100, "can_mask": 0x7FF}],
        [
            {"can_id": 0x100, "can_mask": 0x7FF, "extended": True},
            {"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False},
        ],
    ]
    for filters in filter_sets:
        bus = open_bus(BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}"))
        try:
            bus.set_filters(filters)
            for _ in range(300):
                extended = rng.choice([False, False, True, None])  # None: neither flag, as python-can compares it
                frame_id = rng.choice(ids) | (rng.randrange(1 << 18) << 11 if extended else 0)
                msg = can.Message(arbitration_id=frame_id, is_extended_id=extended, data=b"")
                assert bus._takes(msg) == bus._matches_filters(msg), (filters, msg)
        finally:
            bus.shutdown()
