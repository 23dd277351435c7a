"""Bus load of the contract on classic CAN: frame lengths with and without bit stuffing."""

from __future__ import annotations

from abs_hil.contract.codec import COMMAND_MESSAGES, TRUTH_MESSAGES
from abs_hil.contract.secoc import SECURED_BY

#: The control-cycle messages carry GenMsgCycleTime = this; they follow --rate.
CONTROL_CYCLE_MS = 1


def frame_bits(dlc: int, worst_case: bool) -> int:
    """Bits on the wire of a classic frame with an 11-bit ID, interframe space included:
    47 + 8 DLC, plus up to floor((34 + 8 DLC - 1) / 4) stuff bits in the worst case."""
    stuff = (34 + 8 * dlc - 1) // 4 if worst_case else 0
    return 47 + 8 * dlc + stuff


def bus_load(db, rate_hz: float, bitrate: float) -> dict:
    """Per-message and total load [%] of the DBC's cyclic messages, and the share without
    the bench's truth (what a vehicle bus would carry of the ECU's traffic), each without and
    with SecOC's authenticator frames (``--secoc``). The command messages are alternatives (a
    controller outputs torque or valve modes): only the first counts, and its authenticator."""
    rows = []
    for msg in sorted(db.messages, key=lambda m: m.frame_id):
        cycle = msg.cycle_time
        command = SECURED_BY.get(msg.name, msg.name)
        if not cycle or (command in COMMAND_MESSAGES and command != COMMAND_MESSAGES[0]):
            continue
        per_s = rate_hz if cycle == CONTROL_CYCLE_MS else 1000.0 / cycle
        rows.append(
            {
                "message": msg.name,
                "id": f"0x{msg.frame_id:03X}",
                "cycle_ms": round(1000.0 / per_s, 3),
                "frames_per_s": per_s,
                "load_worst_pct": round(100.0 * per_s * frame_bits(msg.length, True) / bitrate, 2),
                "load_nominal_pct": round(100.0 * per_s * frame_bits(msg.length, False) / bitrate, 2),
                "bench_truth": msg.name in TRUTH_MESSAGES,
                "secoc": msg.name in SECURED_BY,
            }
        )

    def total(key: str, truth: bool, secoc: bool) -> float:
        return round(sum(r[key] for r in rows if (truth or not r["bench_truth"]) and (secoc or not r["secoc"])), 2)

    out = {"rate_hz": rate_hz, "bitrate": bitrate, "messages": rows}
    for label, truth in (("total", True), ("without_truth", False)):
        for load in ("worst", "nominal"):
            out[f"{label}_{load}_pct"] = total(f"load_{load}_pct", truth, False)
            out[f"{label}_with_secoc_{load}_pct"] = total(f"load_{load}_pct", truth, True)
    return out
