"""A diagnostic tester for the ABS controller, on udsoncan's client over can-isotp: every
answer as plain data (DTCs in their text form with their status bits), every failure one
``DiagError`` line (no response in time, a negative response, a response that does not parse)."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import can
import isotp
import udsoncan
import udsoncan.configs
from udsoncan.client import Client
from udsoncan.connections import PythonIsoTpConnection
from udsoncan.exceptions import NegativeResponseException, TimeoutException, UnexpectedResponseException

from abs_hil.contract import diagnostics as d

#: The tester's ISO-TP parameters: the ECU's (padded 8-byte frames), flow control every 8.
TESTER_ISOTP = {"tx_padding": d.PADDING, "tx_data_min_length": 8, "stmin": 0, "blocksize": 8}


class DiagError(Exception):
    """The request failed; the message is one line."""


class _DidCodec(udsoncan.DidCodec):
    """One DID of the contract's table, for udsoncan."""

    def __init__(self, did: d.Did) -> None:
        self.did = did

    def encode(self, *values: Any) -> bytes:
        return self.did.encode(values[0] if len(values) == 1 else values)

    def decode(self, data: bytes) -> Any:
        return self.did.decode(data)

    def __len__(self) -> int:
        return self.did.size


class _RawCodec(udsoncan.DidCodec):
    """A DID not in this ECU's table: its bytes as hex (the rest of the response)."""

    def encode(self, *values: Any) -> bytes:
        return bytes.fromhex(values[0])

    def decode(self, data: bytes) -> str:
        return data.hex()

    def __len__(self) -> int:
        raise udsoncan.DidCodec.ReadAllRemainingData


def client_config(timeout_s: float) -> dict:
    """udsoncan's configuration for this ECU: its DIDs, its extended data records' size."""
    config = dict(udsoncan.configs.default_client_config)
    config.update(
        data_identifiers={did.number: _DidCodec(did) for did in d.DIDS},
        extended_data_size={dtc.number: 1 for dtc in d.DTCS},
        request_timeout=timeout_s,
        p2_timeout=timeout_s,
        p2_star_timeout=max(timeout_s, d.P2_STAR_MS / 1000.0),
    )
    return config


def status_bits(status: int) -> list[str]:
    """The names of the status byte's set bits (ISO 14229-1 Annex D)."""
    return [name for name, bit in d.STATUS_BITS.items() if status & bit]


def dtc_entry(number: int, status: int) -> dict:
    known = d.DTC_BY_NUMBER.get(number)
    return {
        "dtc": d.dtc_code(number),
        "status": status,
        "bits": status_bits(status),
        "text": known.text if known else "not in this ECU's table",
    }


class Tester:
    """A tester on ``bus``: requests to the ECU's request ID (or the functional one), its
    answers on the response ID."""

    def __init__(
        self, bus: can.BusABC, ids: tuple[int, int, int], timeout_s: float = 1.0, functional: bool = False
    ) -> None:
        for name in ("UdsClient", "Connection", "isotp"):  # failures reach the user once, as DiagError
            logging.getLogger(name).addHandler(logging.NullHandler())
        request_id, response_id, functional_id = ids
        address = isotp.Address(
            isotp.AddressingMode.Normal_11bits, txid=functional_id if functional else request_id, rxid=response_id
        )
        self.response_id = response_id
        self.timeout_s = timeout_s
        self.frames_sent = 0  # requests and flow control, as a bus log counts them
        send = bus.send

        def counted(msg: can.Message, timeout: float | None = None) -> None:
            send(msg, timeout)
            self.frames_sent += 1

        bus.send = counted  # type: ignore[method-assign]
        self.stack = isotp.CanStack(bus, address=address, params=TESTER_ISOTP)
        self.client = Client(PythonIsoTpConnection(self.stack), config=client_config(timeout_s))

    @contextmanager
    def session(self) -> Iterator[Tester]:
        """Open the connection, translate the failures into one line each."""
        try:
            with self.client:
                yield self
        except TimeoutException:
            raise DiagError(
                f"no response on {self.response_id:#x} within {self.timeout_s:g} s (is the controller running?)"
            ) from None
        except NegativeResponseException as exc:
            code = exc.response.code
            raise DiagError(f"negative response: {d.NRC.get(code, 'unknown')} ({code:#04x})") from None
        except (UnexpectedResponseException, udsoncan.exceptions.InvalidResponseException) as exc:
            raise DiagError(f"the ECU's response does not parse: {exc}") from None
        except udsoncan.exceptions.ConfigError as exc:
            raise DiagError(str(exc)) from None

    # --- the requests ----------------------------------------------------------------------
    def change_session(self, name: str) -> dict:
        response = self.client.change_session(d.SESSIONS[name])
        timing = response.service_data.p2_server_max, response.service_data.p2_star_server_max
        return {"session": name, "p2_s": timing[0], "p2_star_s": timing[1]}

    def tester_present(self) -> dict:
        self.client.tester_present()
        return {"tester_present": True}

    def read_dtcs(self, mask: int) -> dict:
        response = self.client.get_dtc_by_status_mask(mask)
        dtcs = [dtc_entry(x.id, x.status.get_byte_as_int()) for x in response.service_data.dtcs]
        return {"mask": mask, "availability": response.service_data.status_availability.get_byte_as_int(), "dtcs": dtcs}

    def count_dtcs(self, mask: int) -> dict:
        return {"mask": mask, "count": self.client.get_number_of_dtc_by_status_mask(mask).service_data.dtc_count}

    def supported_dtcs(self) -> dict:
        response = self.client.get_supported_dtc()
        return {"dtcs": [dtc_entry(x.id, x.status.get_byte_as_int()) for x in response.service_data.dtcs]}

    def snapshot(self, number: int) -> dict:
        """A DTC's snapshot record and its extended data (the occurrence and aging counters)."""
        response = self.client.get_dtc_snapshot_by_dtc_number(number, record_number=0xFF)
        dtcs = response.service_data.dtcs
        if not dtcs:
            raise DiagError(f"the ECU sent no record for {d.dtc_code(number)}")
        entry = dtc_entry(number, dtcs[0].status.get_byte_as_int())
        entry["snapshot"] = {
            d.DID_BY_NUMBER[s.did].name if s.did in d.DID_BY_NUMBER else f"{s.did:#06x}": s.data
            for s in dtcs[0].snapshots
        }
        extended = self.client.get_dtc_extended_data_by_dtc_number(number, record_number=0xFF, data_size=1)
        records = {rec.record_number: rec.raw_data[0] for rec in extended.service_data.dtcs[0].extended_data}
        entry["occurrences"] = records.get(d.OCCURRENCE_RECORD)
        entry["aging"] = records.get(d.AGING_RECORD)
        return entry

    def clear_dtcs(self, group: int = d.ALL_DTCS) -> dict:
        self.client.clear_dtc(group)
        return {"cleared": "all" if group == d.ALL_DTCS else d.dtc_code(group)}

    def read_dids(self, numbers: list[int]) -> dict:
        """The DIDs' values; one not in this ECU's table is asked as it is (the ECU refuses it,
        or its bytes come back as hex)."""
        outside = [n for n in numbers if n not in d.DID_BY_NUMBER]
        if len(outside) > 1:  # its length is unknown: only the last DID of a response may be such
            listed = ", ".join(f"{n:04X}" for n in outside)
            raise DiagError(f"at most one DID outside this ECU's table per request ({listed})")
        self.client.config["data_identifiers"].update({n: _RawCodec() for n in outside})
        asked = [n for n in numbers if n not in outside] + outside
        values = self.client.read_data_by_identifier(asked).service_data.values
        unknown = d.Did(0, "not in this ECU's table", "ascii:0")
        out = {}
        for n in numbers:
            did = d.DID_BY_NUMBER.get(n, unknown)
            out[f"{n:04X}"] = {"name": did.name, "value": values.get(n), "unit": did.unit}
        return out

    def valve_test(self, action: str, wheel: int) -> dict:
        """The valve test routine: ``start`` (in the extended session, which it opens), ``stop``
        or ``results``."""
        routine = d.VALVE_TEST_ROUTINE
        if action == "start":
            self.client.change_session(d.SESSIONS["extended"])
            response = self.client.start_routine(routine, bytes((wheel,)))
        elif action == "stop":
            response = self.client.stop_routine(routine)
        else:
            response = self.client.get_routine_result(routine)
        status = response.service_data.routine_status_record
        states = {0: "completed", 1: "running", 2: "stopped"}
        return {"routine": f"{routine:04X}", "wheel": d.WHEELS[wheel], "status": states.get(status[0], status[0])}

    def reset(self, kind: str) -> dict:
        self.client.ecu_reset(d.RESETS[kind])
        return {"reset": kind}
