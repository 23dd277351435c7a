"""The diagnostic contract between the controller (an ABS ECU) and a tester: plain data.

The CAN IDs of UDS over ISO-TP (named in ``diagnostics.dbc`` beside the bus contract, so
that candump and cantools users see them), the DTCs the controller sets (docs/diagnostics.md
gives the table's reasoning), the data identifiers it answers, and the status bits of
ISO 14229-1 Annex D. The server (abs_hil/nodes/uds) and the tester (abs_hil/tools/diag.py)
both read these tables, so the two cannot disagree.
"""

from __future__ import annotations

import struct
from importlib import resources
from pathlib import Path
from typing import NamedTuple

DIAGNOSTICS_DBC = Path(str(resources.files("abs_hil.contract") / "diagnostics.dbc"))

#: Physical request, physical response and functional request IDs (11-bit, normal addressing).
REQUEST_ID, RESPONSE_ID, FUNCTIONAL_ID = 0x7E0, 0x7E8, 0x7DF
#: ISO-TP frames are padded to 8 bytes with this byte, as classic-CAN ECUs do.
PADDING = 0xCC

# --- the DTC status byte, ISO 14229-1 Annex D ---------------------------------------------
TEST_FAILED = 0x01
TEST_FAILED_THIS_CYCLE = 0x02
PENDING = 0x04
CONFIRMED = 0x08
NOT_COMPLETED_SINCE_CLEAR = 0x10
FAILED_SINCE_CLEAR = 0x20
NOT_COMPLETED_THIS_CYCLE = 0x40
WARNING_INDICATOR = 0x80
#: The bits this ECU supports (all eight), sent with every DTC report.
STATUS_AVAILABILITY = 0xFF
#: A DTC's status after a clear, and before its first test: not completed since the clear, nor
#: this operation cycle (Annex D's initialisation).
STATUS_AFTER_CLEAR = NOT_COMPLETED_SINCE_CLEAR | NOT_COMPLETED_THIS_CYCLE
STATUS_BITS = {
    "testFailed": TEST_FAILED,
    "testFailedThisOperationCycle": TEST_FAILED_THIS_CYCLE,
    "pendingDTC": PENDING,
    "confirmedDTC": CONFIRMED,
    "testNotCompletedSinceLastClear": NOT_COMPLETED_SINCE_CLEAR,
    "testFailedSinceLastClear": FAILED_SINCE_CLEAR,
    "testNotCompletedThisOperationCycle": NOT_COMPLETED_THIS_CYCLE,
    "warningIndicatorRequested": WARNING_INDICATOR,
}
#: ReadDTCInformation's DTC format identifier: ISO 14229-1 DTC format.
DTC_FORMAT_ISO14229 = 0x01
#: ClearDiagnosticInformation's group of all DTCs.
ALL_DTCS = 0xFFFFFF


class Dtc(NamedTuple):
    """One diagnostic trouble code: its 3-byte number (2 bytes of SAE J2012 code, 1 byte of
    failure type), the fault it names, whether it requests the warning lamp, and after how
    many operation cycles in a row with a failure it is confirmed (pending before)."""

    number: int
    fault: str  # the monitor's key (nodes/diagnosis.py)
    text: str
    lamp: bool = True
    confirm_cycles: int = 1

    @property
    def code(self) -> str:
        """The readable form, as a tester prints it: ``C0035-31``."""
        return dtc_code(self.number)


def dtc_code(number: int) -> str:
    """SAE J2012's text form of a 3-byte DTC number: a letter (P, C, B, U from the top two
    bits), four hex digits, a dash and the failure-type byte."""
    letter = "PCBU"[(number >> 22) & 0x3]
    return f"{letter}{(number >> 8) & 0x3FFF:04X}-{number & 0xFF:02X}"


def dtc_number(code: str) -> int:
    """A DTC from its text form (``C0035-31``) or a number (``0x403531``); ValueError if neither."""
    text = code.strip().upper()
    if text[:1] in ("P", "C", "B", "U") and len(text) == 8 and text[5] == "-":
        return ("PCBU".index(text[0]) << 22) | (int(text[1:5], 16) << 8) | int(text[6:], 16)
    number = int(text, 0)
    if not 0 <= number <= 0xFFFFFF:
        raise ValueError(f"{code!r} is not a 3-byte DTC")
    return number


WHEELS = ("FL", "FR", "RL", "RR")
#: Wheel-speed sensor codes per wheel (the common chassis codes' pattern), and the failure
#: types of SAE J2012: 31 no signal, 64 signal plausibility failure, 2F signal erratic.
_WHEEL_CODES = {"FL": "C0035", "FR": "C0040", "RL": "C0045", "RR": "C0050"}
_WHEEL_KINDS = (
    ("signal_lost", "31", "no signal (reads 0 while the car moves and the wheel is released)"),
    ("stuck", "64", "implausible: a reading frozen while the car moves"),
    ("erratic", "2F", "erratic: jumps no brake torque and road force can explain"),
)
DTCS: tuple[Dtc, ...] = (
    *(
        Dtc(dtc_number(f"{_WHEEL_CODES[w]}-{ftb}"), f"wheel_{w}_{kind}", f"wheel speed sensor {w}: {text}")
        for w in WHEELS
        for kind, ftb, text in _WHEEL_KINDS
    ),
    Dtc(dtc_number("C0196-64"), "inertial_sensor", "inertial sensor (ax, ay, yaw rate): implausible"),
    # the loop's timeouts: the lamp is lit while the controller is passive (its status flags),
    # not requested beyond, as the sensor faults' lamp is (for the rest of the run)
    *(
        Dtc(dtc_number(code), fault, text, lamp=False)
        for code, fault, text in (
            ("U0125-87", "sensor_timeout", "sensor frames missing: no sensor cycle within the watchdog"),
            ("U1001-87", "driver_demand_timeout", "DriverBrakeDemand missing: the driver's demand stale"),
            ("U1002-87", "command_path_lost", "commands not reaching the modulator: the plant in base braking"),
        )
    ),
    # the bus's integrity: recorded for the workshop, no lamp (the frames were never acted on),
    # confirmed only when it happens again in the next operation cycle
    *(
        Dtc(dtc_number(code), fault, text, lamp=False, confirm_cycles=2)
        for code, fault, text in (
            ("U1003-83", "e2e_crc", "E2E: CRC failures above the threshold in one operation cycle"),
            ("U1003-82", "e2e_counter", "E2E: alive-counter failures above the threshold in one cycle"),
            ("U1004-81", "run_control_rejected", "RunControl frames turned away (replayed, stale, mid-run)"),
            ("U1005-81", "foreign_sender", "another node sends on the controller's command IDs"),
        )
    ),
    Dtc(dtc_number("C1001-49"), "control_law_failed", "the control law's code raised: no commands for the run"),
)
DTC_BY_FAULT = {d.fault: d for d in DTCS}
DTC_BY_NUMBER = {d.number: d for d in DTCS}


class Did(NamedTuple):
    """One data identifier: its number, name, ``struct`` layout (big-endian) and the scale of
    each field (physical = raw x scale), with the unit of the physical value."""

    number: int
    name: str
    layout: str  # struct format, or "ascii:N" for an N-byte text
    scale: float = 1.0
    unit: str = ""

    @property
    def size(self) -> int:
        if self.layout.startswith("ascii:"):
            return int(self.layout[6:])
        return struct.calcsize(self.layout)

    def encode(self, values: tuple[float, ...] | float | str) -> bytes:
        """The DID's bytes from physical values (one, several, or text); raw values saturate at
        the field's range."""
        if self.layout.startswith("ascii:"):
            return str(values).encode("ascii", "replace")[: self.size].ljust(self.size, b" ")
        if not isinstance(values, tuple):
            values = (values,)
        raws = []
        for code, value in zip(self.layout.lstrip(">"), values, strict=True):
            bits = 8 * struct.calcsize(">" + code)
            high = (1 << bits) - 1
            raws.append(min(max(round(float(value) / self.scale), 0), high))
        return struct.pack(self.layout, *raws)

    def decode(self, data: bytes) -> tuple[float, ...] | float | str:
        """Physical values from the DID's bytes: one value, a tuple of several, or text."""
        if self.layout.startswith("ascii:"):
            return data[: self.size].decode("ascii", "replace").rstrip()
        values = tuple(round(raw * self.scale, 6) for raw in struct.unpack(self.layout, data[: self.size]))
        return values[0] if len(values) == 1 else values


VIN, SOFTWARE_NUMBER, SOFTWARE_VERSION, ACTIVE_SESSION = 0xF190, 0xF188, 0xF189, 0xF186
VEHICLE_SPEED, WHEEL_SPEEDS, TIME_INTO_STOP, CONTROLLER_STATE = 0xD001, 0xD002, 0xD003, 0xD004
LAMP, VALVE_MODES, CYCLE_TIME, REJECTED_FRAMES = 0xD005, 0xD006, 0xD007, 0xD008
DIDS: tuple[Did, ...] = (
    Did(VIN, "VIN", "ascii:17"),
    Did(SOFTWARE_NUMBER, "ECU software number", "ascii:16"),
    Did(SOFTWARE_VERSION, "ECU software version", "ascii:8"),
    Did(ACTIVE_SESSION, "active diagnostic session", ">B"),
    Did(VEHICLE_SPEED, "estimated vehicle speed", ">H", 0.01, "km/h"),
    Did(WHEEL_SPEEDS, "wheel speeds FL FR RL RR", ">HHHH", 0.01, "rad/s"),
    Did(TIME_INTO_STOP, "time into the stop", ">I", 0.001, "s"),
    Did(CONTROLLER_STATE, "controller state (0 passive, 1 active, 2 fault)", ">B"),
    Did(LAMP, "warning lamp (0 off, 1 on)", ">B"),
    Did(VALVE_MODES, "valve modes FL FR RL RR (0 apply, 1 hold, 2 dump)", ">BBBB"),
    Did(CYCLE_TIME, "control period and the law's last step", ">HH", 1.0, "us"),
    Did(REJECTED_FRAMES, "rejected frames since start", ">I"),
)
DID_BY_NUMBER = {d.number: d for d in DIDS}
#: What a snapshot record holds (record 1, taken at a DTC's first failure since its clear).
SNAPSHOT_DIDS = (VEHICLE_SPEED, WHEEL_SPEEDS, TIME_INTO_STOP, CONTROLLER_STATE)
SNAPSHOT_RECORD = 0x01
#: Extended data records: 1 the occurrence counter (failed operation cycles), 2 the aging
#: counter (clean operation cycles since the last failure).
OCCURRENCE_RECORD, AGING_RECORD = 0x01, 0x02
EXTENDED_RECORDS = (OCCURRENCE_RECORD, AGING_RECORD)

#: RoutineControl's actuator test: cycle one wheel's valves (apply, hold, dump).
VALVE_TEST_ROUTINE = 0x0201

#: Negative response codes used (ISO 14229-1 Annex A).
NRC = {
    0x10: "generalReject",
    0x11: "serviceNotSupported",
    0x12: "subFunctionNotSupported",
    0x13: "incorrectMessageLengthOrInvalidFormat",
    0x22: "conditionsNotCorrect",
    0x24: "requestSequenceError",
    0x31: "requestOutOfRange",
    0x72: "generalProgrammingFailure",
    0x78: "requestCorrectlyReceived-ResponsePending",
    0x7E: "subFunctionNotSupportedInActiveSession",
    0x7F: "serviceNotSupportedInActiveSession",
}
SESSIONS = {"default": 0x01, "programming": 0x02, "extended": 0x03}
RESETS = {"hard": 0x01, "soft": 0x03}
#: Session timing the server states in its DiagnosticSessionControl response [ms].
P2_MS, P2_STAR_MS = 50, 5000
#: A non-default session falls back to the default after this long without a request [s].
S3_S = 5.0
