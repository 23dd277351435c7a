"""Authenticated commands and RunControl (``--secoc``, contract/secoc.py): AES-CMAC against
RFC 4493's vectors, the freshness value's reconstruction, the key file's errors, and the
verifier's verdicts on forged, replayed, stale and orphaned frames, at both nodes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st
from netns import ROOT

from abs_hil.contract import codec as c
from abs_hil.contract import secoc
from abs_hil.contract.busload import bus_load
from abs_hil.contract.messages import BrakeCommand
from abs_hil.nodes.bus import BusSpec, open_bus
from abs_hil.nodes.controller_node import ControllerService, ServiceConfig, controller_listens
from abs_hil.nodes.plant_node import PlantNode, PlantNodeConfig
from plant_emulator.scenario import load_scenario

KEY_HEX = "2b7e151628aed2a6abf7158809cf4f3c"  # RFC 4493's example key
KEY = bytes.fromhex(KEY_HEX)
RFC4493 = [  # (message, AES-CMAC), RFC 4493 section 4
    ("", "bb1d6929e95937287fa37d129b756746"),
    ("6bc1bee22e409f96e93d7e117393172a", "070a16b46b4d4144f79bdd9dd04a287c"),
    (
        "6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e5130c81c46a35ce411",
        "dfa66747de9ae63030ca32611497c827",
    ),
    (
        "6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e51"
        "30c81c46a35ce411e5fbc1191a0a52eff69f2445df4f9b17ad2b417be66c3710",
        "51f0bebf7e3b9d92fc49741779363cfe",
    ),
]


@pytest.mark.parametrize(("message", "mac"), RFC4493)
def test_aes_cmac_is_rfc_4493s(message: str, mac: str) -> None:
    assert secoc.aes_cmac(KEY, bytes.fromhex(message)).hex() == mac


def test_the_mac_covers_the_frames_id_its_bytes_and_the_full_freshness_value_big_endian() -> None:
    payload, freshness = bytes(range(8)), 0x0102030405060708
    assert secoc.mac_input(0x80, payload, freshness).hex() == "0080" + payload.hex() + "0102030405060708"
    full = secoc.aes_cmac(KEY, secoc.mac_input(0x80, payload, freshness))
    assert secoc.truncated_mac(KEY, 0x80, payload, freshness) == int.from_bytes(full[:4], "big") == 0xB2722032


@given(st.integers(1 << 30, 1 << 50), st.integers(-(1 << 19), (1 << 19) - 1))
def test_the_full_freshness_value_is_rebuilt_from_its_low_bits_within_half_their_span(ref: int, delta: int) -> None:
    sent = ref + delta
    assert secoc.rebuilt_freshness(sent & ((1 << secoc.FRESHNESS_BITS) - 1), ref) == sent


def test_the_freshness_value_is_rebuilt_from_half_a_span_before_to_just_under_half_after() -> None:
    half, mask = 1 << (secoc.FRESHNESS_BITS - 1), (1 << secoc.FRESHNESS_BITS) - 1
    for ref in (1 << 40, (1 << 40) + half + 5):
        for delta in (-half, half - 1, -(half - 1), (1 << secoc.FRESHNESS_BITS) // 3 + 1, 0):
            assert secoc.rebuilt_freshness((ref + delta) & mask, ref) == ref + delta, (ref, delta)
        assert secoc.rebuilt_freshness((ref + half) & mask, ref) == ref - half  # the same low bits


def _key_file(tmp_path: Path, text: str) -> str:
    path = tmp_path / "key.hex"
    path.write_text(text)
    return str(path)


def test_the_key_comes_from_its_file_or_the_environment(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert secoc.load_key(_key_file(tmp_path, KEY_HEX + "\n")) == KEY
    monkeypatch.setenv(secoc.KEY_ENV, _key_file(tmp_path, KEY_HEX))
    assert secoc.load_key(None) == KEY


@pytest.mark.parametrize("text", ["", "00" * 15, "00" * 17, "zz" * 16, KEY_HEX[:-1] + "g"])
def test_a_malformed_key_file_is_one_line_naming_the_file_never_the_key(tmp_path: Path, text: str) -> None:
    path = _key_file(tmp_path, text)
    with pytest.raises(secoc.SecOcError) as err:
        secoc.load_key(path)
    assert str(err.value) == f"{path}: a SecOC key file holds one 128-bit AES key as 32 hex digits"


def test_a_missing_key_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(secoc.KEY_ENV, raising=False)
    with pytest.raises(secoc.SecOcError, match=r"--secoc needs a key file: --secoc-key PATH or \$ABS_HIL_SECOC_KEY"):
        secoc.load_key(None)
    with pytest.raises(secoc.SecOcError, match="cannot read"):
        secoc.load_key(str(tmp_path / "none.hex"))


def test_neither_side_shows_its_key() -> None:
    codec = c.Codec()
    for side in (secoc.Authenticator(codec, KEY), secoc.Verifier(codec, KEY)):
        assert KEY_HEX not in repr(side) and repr(KEY) not in repr(side)
    assert KEY_HEX not in repr(secoc.Verifier(codec, KEY).summary())


class Clock:
    def __init__(self, now: float = 1_800_000_000.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now


def _pair(clock: Clock | None = None) -> tuple[c.Codec, secoc.Authenticator, secoc.Verifier]:
    clock = clock or Clock()
    tx = c.Codec()
    return tx, secoc.Authenticator(tx, KEY, clock), secoc.Verifier(c.Codec(), KEY, clock)


def _command(tx: c.Codec, nm: float = 900.0, answers: int = 3) -> can.Message:
    return c.torque_command_frame(tx, answers, BrakeCommand((nm,) * 4))


def test_a_signed_frame_is_released_by_its_authenticator_and_a_replay_of_both_is_not() -> None:
    tx, signer, verifier = _pair()
    frame = _command(tx)
    auth = signer.authenticator("BrakeTorqueCommand", frame)
    assert verifier.accept(frame) is None  # held until its authenticator
    assert verifier.accept(auth) is frame and verifier.authenticated == 1
    assert verifier.accept(frame) is None and verifier.accept(auth) is None  # the same again: a replay
    assert verifier.rejections[secoc.REPLAYED] == 1


def test_an_unsecured_frame_passes_as_it_is() -> None:
    tx, _, verifier = _pair()
    frame = c.driver_demand_frame(tx, (1.0,) * 4)
    assert verifier.accept(frame) is frame and verifier.authenticated == 0


def test_a_forger_with_the_dbc_but_not_the_key_is_turned_away() -> None:
    """Its frame one counter on, with valid E2E: held, never proven, replaced by the genuine
    frame of that counter (counted); its own authenticator, with a MAC it cannot compute: bad."""
    tx, signer, verifier = _pair()
    genuine = _command(tx)
    genuine_auth = signer.authenticator("BrakeTorqueCommand", genuine)
    forger = c.Codec()
    forged = forger.encode("BrakeTorqueCommand", dict.fromkeys(c.BRAKE_TORQUES, 0) | {"SensorCounter": 3}, counter=1)
    assert verifier.accept(genuine) is None and verifier.accept(forged) is None
    assert verifier.accept(genuine_auth) is genuine
    newer = (secoc.freshness_now(verifier._clock) + 5) & ((1 << secoc.FRESHNESS_BITS) - 1)  # fresh, as it may read
    guessed = forger.encode("BrakeTorqueCommandAuth", {"Freshness": newer, "Mac": 12345}, counter=1)
    assert verifier.accept(guessed) is None and verifier.rejections[secoc.BAD_MAC] == 1
    nxt = _command(tx)  # the genuine counter 1: the forged frame was held under it until now
    assert verifier.accept(nxt) is None and verifier.rejections[secoc.UNAUTHENTICATED] == 0  # the guess consumed it
    assert verifier.accept(signer.authenticator("BrakeTorqueCommand", nxt)) is nxt


def test_a_frame_altered_after_signing_fails_its_mac() -> None:
    tx, signer, verifier = _pair()
    frame = _command(tx)
    auth = signer.authenticator("BrakeTorqueCommand", frame)
    altered = _command(c.Codec(), nm=0.0)  # the same counter (0), another payload
    assert verifier.accept(altered) is None and verifier.accept(auth) is None
    assert verifier.rejections[secoc.BAD_MAC] == 1


def test_stale_freshness_and_an_authenticator_without_its_frame_are_counted() -> None:
    clock = Clock()
    tx, signer, verifier = _pair(clock)
    frame = _command(tx)
    auth = signer.authenticator("BrakeTorqueCommand", frame)
    clock.now += secoc.ACCEPTANCE_WINDOW_S + 0.01  # it arrives later than the window allows
    assert verifier.accept(frame) is None and verifier.accept(auth) is None
    assert verifier.rejections[secoc.STALE] == 1
    assert verifier.accept(signer.authenticator("BrakeTorqueCommand", _command(tx))) is None
    assert verifier.rejections[secoc.ORPHAN] == 1
    assert verifier.summary()["rejections"][secoc.ORPHAN] == 1


def test_each_sender_s_freshness_is_its_clock_and_rises_by_one_within_a_tick() -> None:
    clock = Clock()
    tx, signer, verifier = _pair(clock)
    sent = []
    for _ in range(5):  # five frames in one 100 us tick: each fresher than the last
        frame = _command(tx)
        auth = signer.authenticator("BrakeTorqueCommand", frame)
        sent.append(int(c.Codec().decode(auth).signals["Freshness"]))
        assert verifier.accept(frame) is None and verifier.accept(auth) is frame
    now = secoc.freshness_now(clock) & ((1 << secoc.FRESHNESS_BITS) - 1)
    assert sent == [now + k for k in range(5)] and verifier.authenticated == 5
    clock.now += 1.0  # a second later: the clock's value again
    auth = signer.authenticator("BrakeTorqueCommand", _command(tx))
    assert int(c.Codec().decode(auth).signals["Freshness"]) == now + 10_000


def test_every_rejection_is_counted_once_by_its_cause() -> None:
    clock = Clock()
    tx, signer, verifier = _pair(clock)
    forger = c.Codec()
    for _ in range(2):  # a forged frame held, then replaced by the genuine one of its counter
        verifier.accept(forger.encode("BrakeTorqueCommand", dict.fromkeys(c.BRAKE_TORQUES, 0) | {"SensorCounter": 3}))
        frame = _command(tx)
        auth = signer.authenticator("BrakeTorqueCommand", frame)
        assert verifier.accept(frame) is None and verifier.accept(auth) is frame
        assert verifier.accept(frame) is None and verifier.accept(auth) is None  # replayed
        assert verifier.accept(auth) is None  # its frame gone: an orphan
    late = [(f, signer.authenticator("BrakeTorqueCommand", f)) for f in (_command(tx), _command(tx))]
    clock.now += 1.0
    for frame, auth in late:
        assert verifier.accept(frame) is None and verifier.accept(auth) is None  # stale
    counts = verifier.summary()["rejections"]
    assert counts[secoc.UNAUTHENTICATED] == 2 and counts[secoc.REPLAYED] == 2 and counts[secoc.ORPHAN] == 2
    assert counts[secoc.STALE] == 2


def test_the_acceptance_window_is_half_a_second_to_the_tick() -> None:
    for ticks, accepted in ((secoc.WINDOW_TICKS, True), (secoc.WINDOW_TICKS + 1, False)):
        clock = Clock()
        tx, signer, verifier = _pair(clock)
        frame = _command(tx)
        auth = signer.authenticator("BrakeTorqueCommand", frame)
        clock.now += ticks * secoc.FRESHNESS_TICK_S + secoc.FRESHNESS_TICK_S / 2  # mid-tick: no rounding at issue
        assert verifier.accept(frame) is None and (verifier.accept(auth) is frame) == accepted
    assert secoc.WINDOW_TICKS == 5000


def test_two_forged_macs_are_two_bad_macs() -> None:
    clock = Clock()
    tx, signer, verifier = _pair(clock)
    for k in range(2):
        frame = _command(tx)
        genuine = c.Codec().decode(signer.authenticator("BrakeTorqueCommand", frame)).signals
        forged = c.Codec().encode(
            "BrakeTorqueCommandAuth", {"Freshness": genuine["Freshness"], "Mac": genuine["Mac"] ^ 1}, counter=k
        )
        assert verifier.accept(frame) is None and verifier.accept(forged) is None
    assert verifier.rejections[secoc.BAD_MAC] == 2 and verifier.authenticated == 0


@pytest.mark.parametrize("length", [0, 1, 6])
def test_a_secured_frame_of_another_length_is_left_to_the_codec(length: int) -> None:
    """It cannot be authenticated; the codec rejects it as a wrong DLC, counted by cause."""
    _, _, verifier = _pair()
    short = can.Message(arbitration_id=0x80, data=bytes(length), is_extended_id=False)
    assert verifier.accept(short) is short and not verifier.rejections
    assert verifier.codec.decode(short) is None and verifier.codec.rejections[c.DLC] == 1


def test_a_contract_without_the_authenticators_is_refused(tmp_path: Path) -> None:
    text = c.DEFAULT_DBC.read_text()
    start = text.index("BO_ 136 BrakeTorqueCommandAuth")
    stripped = tmp_path / "no-auth.dbc"
    stripped.write_text(text[:start] + text[text.index("BO_ 137 ") :])
    with pytest.raises(secoc.SecOcError, match="no BrakeTorqueCommandAuth"):
        secoc.Authenticator(c.Codec(stripped), KEY)


def test_with_secoc_the_plant_applies_only_authenticated_commands(tmp_path: Path) -> None:
    key = _key_file(tmp_path, KEY_HEX)
    bus = open_bus(BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}"))
    try:
        cfg = PlantNodeConfig(mode="realtime", rate_hz=200.0, command_deadline=None, secoc=True, secoc_key=key)
        node = PlantNode(bus, load_scenario("high_mu"), cfg)
        assert set(secoc.SECURED_BY) - {"RunControlAuth"} <= set(cfg.listens)
        ecu = c.Codec()
        signer = secoc.Authenticator(ecu, KEY)
        node._counter, node._published_at = 3, 0.0
        node._published_by_counter[3] = node._published_at = time.time()
        forged = _command(c.Codec(), nm=0.0)
        assert not node._handle(forged, None) and node._command == node.scenario.driver_torque_nm
        frame = _command(ecu, nm=1234.0)
        frame.timestamp = node._published_at + 0.0001  # as the bus stamps it (a stalled test is no late command)
        assert not node._handle(frame, None)  # held: no authenticator yet
        assert node._handle(signer.authenticator("BrakeTorqueCommand", frame), None)
        assert node._command == (1234.0,) * 4 and node.summary()["secoc"]["authenticated"] == 1
    finally:
        bus.shutdown()


def test_with_secoc_a_forged_run_control_never_reaches_the_controllers_rules(tmp_path: Path) -> None:
    """A forged stop of the run's id and counter would end the run (E2E cannot tell); with
    --secoc it is held unproven, and only the plant's signed start and stop act."""
    key = _key_file(tmp_path, KEY_HEX)
    bus = open_bus(BusSpec("virtual", f"t-{uuid.uuid4().hex[:8]}"))
    try:
        cfg = ServiceConfig(secoc=True, secoc_key=key)
        assert "RunControlAuth" in controller_listens(cfg)
        service = ControllerService(bus, cfg)
        plant = c.Codec()
        signer = secoc.Authenticator(plant, KEY)

        def run_control(command: str, sign: bool, codec: c.Codec = plant) -> None:
            frame = codec.encode("RunControl", {"Command": c.RUN_COMMANDS[command], "RunId": 7, "CyclePeriod": 1000})
            service.handle(frame)
            if sign:
                service.handle(signer.authenticator("RunControl", frame))

        run_control("start", sign=False)
        assert service.runs_started == 0
        run_control("start", sign=True)
        assert service.runs_started == 1 and service.in_run
        run_control("stop", sign=False, codec=c.Codec())
        assert service.in_run and service.summary()["secoc"]["pending"] == 1
    finally:
        bus.shutdown()


@pytest.mark.slow
def test_lockstep_with_secoc_brakes_as_without(tmp_path: Path) -> None:
    """The MAC changes the frames, not the loop: the same stop, KPI for KPI."""
    key = _key_file(tmp_path, KEY_HEX)
    runs = {}
    for on in (False, True):
        p = subprocess.run(
            [sys.executable, "-m", "abs_hil", "run", "--format", "json", *(["--secoc", "--secoc-key", key] * on)],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=300,
        )
        assert p.returncode == 0, p.stderr[-2000:]
        runs[on] = json.loads(p.stdout)
    for kpi in ("bd_m", "bd_ratio", "stop_time_s", "ise", "ise_per_wheel", "iaca_nm", "lock_above_15kmh_s"):
        assert runs[True][kpi] == runs[False][kpi], kpi
    assert runs[True]["plant"]["secoc"]["authenticated"] == runs[True]["plant"]["valid_commands"] > 3000
    assert runs[False]["plant"]["secoc"] is None


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["controller", "--secoc"], "--secoc needs a key file"),
        (["plant", "--secoc", "--secoc-key", "KEY"], "a SecOC key file holds one 128-bit AES key"),
        (["run", "--secoc-key", "KEY"], "--secoc-key is for --secoc"),
    ],
)
def test_secoc_without_a_good_key_is_one_line_and_exit_2(tmp_path: Path, args: list[str], message: str) -> None:
    bad = _key_file(tmp_path, "secret-not-hex")
    argv = [bad if a == "KEY" else a for a in args]
    env = {k: v for k, v in os.environ.items() if k != secoc.KEY_ENV}
    p = subprocess.run([sys.executable, "-m", "abs_hil", *argv], capture_output=True, text=True, cwd=ROOT, env=env)
    assert p.returncode == 2 and message in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert "secret" not in p.stderr


def test_busload_states_the_load_with_and_without_secoc() -> None:
    report = bus_load(c.Codec().db, 1000.0, 1e6)
    auth = next(r for r in report["messages"] if r["message"] == "BrakeTorqueCommandAuth")
    assert auth["secoc"] and not any(r["message"] == "ValveModeCommandAuth" for r in report["messages"])
    assert report["total_with_secoc_worst_pct"] == pytest.approx(report["total_worst_pct"] + auth["load_worst_pct"])
