"""Over real SocketCAN vcan0 inside vcan-vm: plant and controller as two processes,
can-utils' candump sees the frames and cantools decodes them; a missing interface is
a one-line error that says how to create it."""

from __future__ import annotations

import json
import re
import sys
import textwrap
from pathlib import Path

import pytest
from netns import ABS_HIL, ROOT, VCAN, in_vcan_vm

pytestmark = VCAN
PYTHON = sys.executable
CANDUMP_RCVBUF = 16 * 2**20  # bytes of socket receive buffer for every candump

SHORT = """\
name: short
description: A short stop for slow buses, 60 -> 30 km/h
initial_speed_kmh: 60
exit_speed_kmh: 30
road: {mu: 1.0}
driver: {brake_torque_front_nm: 2500, brake_torque_rear_nm: 1500}
gains: {smc: [54, 24], smc-ndob: [17, 12]}
"""


@pytest.fixture(scope="module")
def vcan_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One vcan-vm boot: a recorded run over vcan0, its decode, and the missing-interface error."""
    out = tmp_path_factory.mktemp("vcan")
    (out / "short.yaml").write_text(SHORT)
    script = textwrap.dedent(f"""\
        set -u
        cd {out}
        # With its default 208 KiB socket buffer, a candump paused 300 ms lost 150 of a run's
        # 8262 frames; 16 MB holds a whole run while the busy guest pauses it.
        candump -r {CANDUMP_RCVBUF} -L vcan0 > candump.log & CD=$!
        sleep 0.3
        {ABS_HIL} run --iface vcan0 --scenario short.yaml --algo smc-ndob --format json > run.json 2> run.err
        echo $? > run.rc
        sleep 0.3; kill $CD
        {PYTHON} -m cantools decode {ROOT}/dbc/abs_hil.dbc < candump.log > decoded.txt 2> decode.err
        echo $? > decode.rc
        {ABS_HIL} controller --iface vcan7 > novcan.out 2> novcan.err
        echo $? > novcan.rc
        mkdir -p cl; (cd cl && exec candump -r {CANDUMP_RCVBUF} -l vcan0) & CL=$!
        sleep 0.3
        {ABS_HIL} run --iface vcan0 --scenario short.yaml --algo smc --log abs.log --format json > run2.json 2> run2.err
        sleep 0.3; kill $CL; wait $CL 2>/dev/null; cd {out}
        mv cl/candump-*.log candump_l.log
        {ABS_HIL} kpi candump_l.log --scenario short.yaml --format json > kpi_candump.json 2> kpi_candump.err
        {ABS_HIL} decode candump_l.log -o candump_l.csv 2> decode_l.err; echo $? > decode_l.rc
        candump -r {CANDUMP_RCVBUF} -T 5000 -L vcan0 > replayed.log & CR=$!
        sleep 0.3
        canplayer -I abs.log; echo $? > canplayer.rc
        wait $CR  # candump ends after 5 s without a frame: all it queued is written
        {PYTHON} -m cantools decode {ROOT}/dbc/abs_hil.dbc < abs.log > abs_decoded.txt 2> abs_decode.err
    """)
    p = in_vcan_vm(script)
    if (out / "abs.log").exists() is False:
        pytest.fail("the second run did not write its log: " + (out / "run2.err").read_text())
    assert p.returncode == 0, p.stdout + p.stderr
    return out


def test_run_over_vcan0_equals_the_quantised_offline_loop(vcan_run: Path) -> None:
    from abs_hil.nodes.loop import RunConfig, simulate
    from plant_emulator.scenario import load_scenario

    assert (vcan_run / "run.rc").read_text().strip() == "0", (vcan_run / "run.err").read_text()
    run = json.loads((vcan_run / "run.json").read_text())
    offline = simulate(load_scenario(str(vcan_run / "short.yaml")), RunConfig(quantise=True)).summary()
    for key in ("bd_m", "ise", "iaca_nm"):
        assert run[key] == offline[key], key
    assert run["nodes_ok"] and run["plant"]["missing_commands"] == 0


def test_candump_sees_every_cycle(vcan_run: Path) -> None:
    run = json.loads((vcan_run / "run.json").read_text())
    lines = (vcan_run / "candump.log").read_text().splitlines()
    ids = [re.match(r"\(\d+\.\d+\) vcan0 ([0-9A-F]{3})#", line).group(1) for line in lines]
    cycles = run["plant"]["steps"] + 1
    assert ids.count("102") == cycles  # VehicleReference, once per cycle
    assert ids.count("080") == cycles  # one brake command per cycle
    assert ids.count("050") == 2  # RunControl start and stop


def test_cantools_decodes_the_candump_log(vcan_run: Path) -> None:
    assert (vcan_run / "decode.rc").read_text().strip() == "0", (vcan_run / "decode.err").read_text()
    decoded = (vcan_run / "decoded.txt").read_text()
    for name in (
        "WheelSpeedsFront(",
        "VehicleReference(",
        "WheelLoads(",
        "BrakeTorqueCommand(",
        "ControllerStatus(",
        "PlantStatus(",
        "RunControl(",
    ):
        assert name in decoded
    assert "Command: start" in decoded and "ControllerState: active" in decoded


def test_missing_interface_says_how_to_create_it(vcan_run: Path) -> None:
    assert (vcan_run / "novcan.rc").read_text().strip() == "2"
    err = (vcan_run / "novcan.err").read_text().strip()
    assert len(err.splitlines()) == 1
    assert "ip link add dev vcan7 type vcan" in err and "modprobe vcan" in err


def test_a_candump_recording_of_a_run_gives_the_runs_kpis(vcan_run: Path) -> None:
    run = json.loads((vcan_run / "run2.json").read_text())
    from_candump = json.loads((vcan_run / "kpi_candump.json").read_text())
    for key in ("bd_m", "ise", "iaca_nm"):
        assert from_candump[key] == pytest.approx(run[key], rel=0.005), key
    assert from_candump["controller"] == "smc"
    assert (vcan_run / "decode_l.rc").read_text().strip() == "0"
    assert "E2E rejections: none" in (vcan_run / "decode_l.err").read_text()


def test_an_abs_hil_log_replays_with_canplayer_and_decodes_with_cantools(vcan_run: Path) -> None:
    assert (vcan_run / "canplayer.rc").read_text().strip() == "0"
    original = [line.split(" ")[2] for line in (vcan_run / "abs.log").read_text().splitlines()]
    replayed = [line.split(" ")[2] for line in (vcan_run / "replayed.log").read_text().splitlines()]
    assert replayed == original
    decoded = (vcan_run / "abs_decoded.txt").read_text()
    assert decoded.count("VehicleReference(") == original.count(
        next(f for f in original if f.startswith("102#"))
    ) or decoded.count("VehicleReference(") == sum(f.startswith("102#") for f in original)


def test_secoc_on_can_fd_over_vcan0_with_its_72_byte_mtu(tmp_path: Path) -> None:
    """``--fd --secoc`` over real SocketCAN: vcan0's MTU is CAN FD's 72 bytes; the run brakes
    as the quantised offline loop; candump sees each command as one 32-byte FD frame (``##``)
    and no classic authenticator; cantools decodes the FD frames with the FD contract."""
    (tmp_path / "short.yaml").write_text(SHORT)
    (tmp_path / "k.key").write_text("2b7e151628aed2a6abf7158809cf4f3c\n")
    script = textwrap.dedent(f"""\
        set -u
        cd {tmp_path}
        cat /sys/class/net/vcan0/mtu > mtu.txt
        candump -r {CANDUMP_RCVBUF} -L vcan0 > candump.log & CD=$!
        sleep 0.3
        {ABS_HIL} run --iface vcan0 --fd --secoc --secoc-key k.key --scenario short.yaml --format json \\
            > run.json 2> run.err
        echo $? > run.rc
        sleep 0.3; kill $CD
        {PYTHON} -m cantools decode {ROOT}/dbc/abs_hil_fd.dbc < candump.log > decoded.txt 2> decode.err
    """)
    p = in_vcan_vm(script)
    assert p.returncode == 0, p.stdout + p.stderr
    assert (tmp_path / "mtu.txt").read_text().strip() == "72"
    assert (tmp_path / "run.rc").read_text().strip() == "0", (tmp_path / "run.err").read_text()
    run = json.loads((tmp_path / "run.json").read_text())
    from abs_hil.nodes.loop import RunConfig, simulate
    from plant_emulator.scenario import load_scenario

    offline = simulate(load_scenario(str(tmp_path / "short.yaml")), RunConfig(quantise=True)).summary()
    for key in ("bd_m", "ise", "iaca_nm"):
        assert run[key] == offline[key], key
    assert run["plant"]["secoc"]["authenticated"] >= run["plant"]["valid_commands"] == run["plant"]["steps"] + 1
    lines = (tmp_path / "candump.log").read_text().splitlines()
    commands = [line.split(" ")[2] for line in lines if line.split(" ")[2].startswith("080")]
    assert len(commands) == run["plant"]["steps"] + 1
    assert all(re.fullmatch(r"080##[0-9A-F]{65}", f) for f in commands)  # flags nibble + 32 bytes
    assert not any(line.split(" ")[2].startswith(("088", "058")) for line in lines)
    decoded = (tmp_path / "decoded.txt").read_text()
    assert "BrakeTorqueCommand(" in decoded and "MacHigh:" in decoded


def test_uds_over_vcan0_with_candump_and_cantools(tmp_path: Path) -> None:
    """The controller's UDS server over real SocketCAN: abs-hil diag (udsoncan over can-isotp)
    runs every service against ``abs-hil controller --iface vcan0``; candump sees the ISO-TP
    frames on 0x7E0/0x7E8 and cantools names them with dbc/diagnostics.dbc."""
    diag = f"{ABS_HIL} diag --iface vcan0 --timeout 5 --format json"
    script = textwrap.dedent(f"""\
        set -u
        cd {tmp_path}
        candump -r {CANDUMP_RCVBUF} -L vcan0 > candump.log & CD=$!
        {ABS_HIL} controller --iface vcan0 --dtc-file dtc.json --format json > ctrl.json 2> ctrl.err & CT=$!
        for i in $(seq 600); do grep -q serving ctrl.err && break; sleep 0.1; done
        {diag} session extended > session.json
        {diag} read-dtc --supported > supported.json
        {diag} read-dtc --count --mask 0xFF > count.json
        {diag} read-did F190 F189 D004 D007 > dids.json
        {diag} snapshot C0035-31 > snapshot.json
        {diag} routine start --wheel RL > routine.json
        {diag} clear-dtc > clear.json
        {diag} reset soft > reset.json
        {diag} read-did 1234 > unknown.json 2> unknown.err; echo $? > unknown.rc
        kill -INT $CT; wait $CT
        sleep 0.3; kill $CD
        {PYTHON} -m cantools decode {ROOT}/dbc/diagnostics.dbc < candump.log > decoded.txt 2> decode.err
    """)
    p = in_vcan_vm(script)
    assert p.returncode == 0, p.stdout + p.stderr

    def read(name: str) -> dict:
        return json.loads((tmp_path / name).read_text())

    assert read("session.json")["session"] == "extended"
    supported = read("supported.json")["dtcs"]
    assert len(supported) == 21 and {x["status"] for x in supported} == {0x50}  # a multi-frame response
    assert read("count.json")["count"] == 21
    dids = read("dids.json")
    assert dids["F190"]["value"] == "ABSHILBENCH000001" and dids["D007"]["value"][0] == 1000.0
    assert read("snapshot.json")["snapshot"] == {}  # never failed: no snapshot
    assert read("routine.json")["status"] == "completed"
    assert read("clear.json") == {"cleared": "all"} and read("reset.json") == {"reset": "soft"}
    assert (tmp_path / "unknown.rc").read_text().strip() == "1"
    assert "requestOutOfRange (0x31)" in (tmp_path / "unknown.err").read_text()
    uds = read("ctrl.json")["diagnostics"]["uds"]
    assert uds["requests"] >= 9 and uds["negative_responses"]["requestOutOfRange"] == 1
    lines = (tmp_path / "candump.log").read_text().splitlines()
    assert any(" 7E0#" in line for line in lines) and any(" 7E8#" in line for line in lines)
    decoded = (tmp_path / "decoded.txt").read_text()
    assert "DiagRequest(" in decoded and "DiagResponse(" in decoded
