"""One row of the fault matrix: the case's evidence from the nodes' typed reports, what
detected the fault, the reaction and recovery, and the verdicts."""

from __future__ import annotations

from typing import Any

from abs_hil.contract.codec import WHEEL_SUFFIX, Codec
from abs_hil.tools.faults.cases import CampaignConfig, FaultCase
from abs_hil.tools.faults.checks import (
    always,
    clean_run,
    dtcs_as_stated,
    kill_premise_broken,
    replay_premise_broken,
    restart_premise_broken,
    sensors_found_at,
    timing_misses,
)
from abs_hil.tools.faults.summaries import (
    CaseEvidence,
    ControllerReport,
    GatewayReport,
    PlantReport,
    ThirdNodeReport,
)
from plant_emulator.bounds import locked_wheel_distance
from plant_emulator.scenario import load_scenario


def kill_episode(plant: PlantReport, killed_at: float | None) -> dict | None:
    """The plant's fallback episode that a controller kill at ``killed_at`` (monotonic s)
    caused: the one in effect then or the first after it. Not the first loss, which on a
    slow machine may be a start-up stall; not found by simulated time, which lags the wall
    clock after the plant's schedule slipped."""
    if killed_at is None:
        return None
    for episode in plant.fallbacks:
        regained = episode.get("regained_monotonic_s")
        if regained is None or regained > killed_at:
            return {
                **episode,
                "detected_after_kill_ms": round((episode["lost_monotonic_s"] - killed_at) * 1000.0, 2),
                "regained_after_kill_s": round(regained - killed_at, 3) if regained is not None else None,
            }
    return None


def _logger_lost(cfg: CampaignConfig, outcome: dict, log: dict) -> tuple[int, str]:
    """Frames the logger lost: every sender's own count against the log's; where a sender was
    killed (its count died with it), the alive-counter gaps of the plant's messages."""
    if outcome["sent_on_a"] is not None:
        return outcome["sent_on_a"] - log.get("frames", 0), "frame counts"
    plant_ids = {m.name for m in Codec(cfg.dbc).db.messages if "PlantEmulator" in m.senders}
    return sum(v for k, v in log.get("lost_by_counter", {}).items() if k in plant_ids), "alive counters"


def evidence(cfg: CampaignConfig, case: FaultCase, outcome: dict, log: dict, lost: int) -> CaseEvidence:
    """The case's evidence: the nodes' reports, the bus log's witness, the logger's count
    (``lost``: the frames it lost)."""
    run_summary = outcome["plant"] or {}
    plant = PlantReport.from_summary(run_summary["plant"]) if run_summary.get("plant") else None
    ctrl = ControllerReport.from_summary(outcome["controller"])
    bd_min = run_summary.get("bd_min_m")
    return CaseEvidence(
        rate_hz=cfg.rate_hz,
        timeout_cycles=cfg.timeout_cycles,
        plant=plant,
        controller=ctrl,
        controller_reported=outcome["controller"] is not None,
        third_node=ThirdNodeReport.from_summary(outcome["third_node"]) if outcome["third_node"] else None,
        third_node_rate_hz=case.third_node[2] if case.third_node else None,
        gateway=GatewayReport.from_summary(outcome["gateway"]) if outcome["gateway"] else None,
        kill=case.kill,
        kill_episode=kill_episode(plant, outcome["killed_at"]) if plant and case.kill == "controller" else None,
        restart_margin_s=outcome.get("restart_margin_s"),
        bd_ratio=run_summary.get("bd_ratio", 1.0),
        bd_ratio_base_braking=round(locked_wheel_distance(load_scenario(cfg.scenario)) / bd_min, 5) if bd_min else 1.0,
        wheel_lock=bool(run_summary.get("wheel_lock")),
        frames_rejected=ctrl.rejected_total + (plant.rejected_total if plant else 0),
        missed_commands_pct=round(100.0 * plant.missing_commands / (plant.steps + 1), 2) if plant else 0.0,
        warning_lamp_frames=outcome["warning_lamp_frames"],
        sensor_silence_max_ms=outcome["sensor_silence_max_ms"],
        sensor_faults=case.sensor_faults,
        max_lock_s=run_summary.get("max_lock_s", 0.0),
        abs_off_frames=outcome.get("abs_off_frames", 0),
        logger_frames_lost=lost,
        logger_error=str(log.get("error") or log.get("write_errors") or "") or None,
        failures=tuple(outcome["failures"]),
        dtcs=outcome.get("dtcs") or {},
        dtc_error=outcome.get("dtc_error"),
        expected_dtcs=case.dtcs,
        clean=clean_run in case.checks,
    )


def _detection_ms(ev: CaseEvidence, timed: list[float]) -> float | None:
    """How long the fault took to detect: for a killed node, the time of the node that must
    detect it (a restarted controller's own start-up is another matter); else the slowest."""
    if ev.kill == "controller":
        return round(ev.kill_episode["after_s"] * 1000.0, 2) if ev.kill_episode is not None else None
    if ev.kill == "plant" and ev.controller.passive_episodes:
        return round(ev.controller.detection_max_us / 1000.0, 2)
    return round(max(timed), 2) if timed else None


def _not_judged(ev: CaseEvidence) -> str | None:
    """Why the case's own claim cannot be judged on this run, if it cannot."""
    if ev.third_node and ev.third_node.kind == "replay":
        return replay_premise_broken(ev)
    return kill_premise_broken(ev) or restart_premise_broken(ev)


def _accounts(
    ev: CaseEvidence, plant: PlantReport, restarted: bool
) -> tuple[list[str], list[float], list[str], list[str]]:
    """What detected the fault (and how fast), how the nodes reacted, how they recovered."""
    ctrl = ev.controller
    detections: list[str] = []
    timed: list[float] = []
    reaction: list[str] = []
    recovery: list[str] = []
    for who, rej in (("controller", ctrl.rejections), ("plant", plant.rejections)):
        causes = ", ".join(f"{k} {v}" for k, v in rej.items() if v)
        if causes:
            detections.append(f"{who} E2E/DBC check on receipt: {causes}")
    for who, account in (("controller", ctrl.secoc), ("plant", plant.secoc)):
        causes = ", ".join(f"{k} {v}" for k, v in (account or {}).get("rejections", {}).items() if v)
        if causes:
            detections.append(f"{who} SecOC: {causes}")
            reaction.append(f"{who}: frames without a valid authenticator never used")
    run_control = ", ".join(f"{k} {v}" for k, v in ctrl.run_control_rejected.items() if v)
    if run_control:
        detections.append(f"controller RunControl rules: {run_control}")
        reaction.append("RunControl frames turned away: the run neither restarted nor reset")
    if ctrl.driver_demand_stale_episodes:
        detections.append(f"controller: the driver's demand stale ({ctrl.driver_demand_stale_episodes}x)")
        reaction.append("controller passive while the driver's demand was stale (lamp on)")
    if ctrl.resynchronised_cycles:
        reaction.append("controller clock set by the frames' timestamps after a silence past the counter's span")
    if ctrl.frames_lost_by_counter:
        detections.append(f"controller alive counter: {ctrl.frames_lost_by_counter} frames lost")
    if ctrl.foreign_sender_on_command_ids:
        detections.append(f"controller: {ctrl.foreign_sender_on_command_ids} frames of a foreign sender on its IDs")
    if ctrl.passive_episodes > 0:
        timed.append(ctrl.detection_max_us / 1000.0)
        detections.append(
            f"controller watchdog ({ctrl.passive_episodes}x) after at most {ctrl.detection_max_us / 1000.0:.1f} ms "
            f"(set to {ctrl.watchdog_s * 1000:.0f} ms of silence)"
        )
        reaction.append(f"controller passive {ctrl.passive_episodes}x (no commands, warning lamp on)")
        recovery.append("controller active again on the next complete sensor cycle")
    if plant.fell_back:
        ms = plant.fallback_detection_s * 1000.0
        timed.append(ms)
        detections.append(
            f"plant command timeout after {ms:.1f} ms (at {ev.timeout_cycles * ev.cycle_ms:.0f} ms, checked per step)"
        )
        reaction.append(
            f"plant base braking {plant.fallback_episodes}x, {plant.base_braking_cycles} cycles; "
            f"ABS lost at t = {plant.abs_lost_at_s:.3f} s"
        )
        if plant.abs_regained_at_s is not None:
            recovery.append(f"ABS regained at t = {plant.abs_regained_at_s:.3f} s")
    found_at = sensors_found_at(ev)
    for fault in ev.sensor_faults:
        found = found_at[fault.sensor]
        if found is not None:
            ms = (found - fault.t_s) * 1000.0
            timed.append(ms)
            detections.append(f"controller sensor monitoring: {fault.sensor} {fault.kind} found after {ms:.0f} ms")
    lost = [w for w, at in zip(WHEEL_SUFFIX, ctrl.wheel_sensor_lost_at_s, strict=True) if at is not None]
    if len(lost) > 1 or ev.abs_off_frames:
        reaction.append(f"ABS off: base braking, warning lamp on ({', '.join(lost)} lost)")
    elif lost:
        reaction.append(f"{lost[0]} released, then braked with a share of its axle partner's command; warning lamp on")
    if ctrl.inertial_fault_at_s is not None:
        reaction.append("speed estimate from the wheels' forces instead of the accelerometer; warning lamp on")
    killed = ev.kill_episode
    if killed is not None:
        ms = killed["after_s"] * 1e3
        reaction.append(f"the kill: ABS lost at t = {killed['lost_at_s']:.3f} s, after {ms:.1f} ms")
        if killed["regained_at_s"] is not None:
            recovery.append(f"ABS back with the new controller at t = {killed['regained_at_s']:.3f} s")
    if plant.stale_commands:
        detections.append(f"plant: {plant.stale_commands} commands too old to apply")
    if ctrl.held_frames:
        reaction.append(f"controller held {ctrl.held_frames} missing frames one cycle")
    if ctrl.incomplete_cycles:
        reaction.append(f"{ctrl.incomplete_cycles} incomplete cycles skipped")
    if plant.missing_commands:
        reaction.append(f"plant held the last command in {plant.missing_commands} cycles")
    if sum(ctrl.rejections.values()) + sum(plant.rejections.values()):
        reaction.append("rejected frames never applied")
    if ev.kill == "plant" and restarted:
        recovery.append(f"controller served the new plant ({ctrl.runs_started} runs)")
    return detections, timed, reaction, recovery


def matrix_row(cfg: CampaignConfig, case: FaultCase, outcome: dict, log: dict) -> dict[str, Any]:
    """One row of the fault matrix (JSON-ready), with the case's verdicts."""
    lost, lost_by = _logger_lost(cfg, outcome, log)
    ev = evidence(cfg, case, outcome, log, lost)
    exposed = case.exposure(ev) if case.exposure is not None else []
    base = always(ev, bound=not exposed)
    checked = [(check.__name__, check(ev)) for check in case.checks] if ev.plant is not None else []
    checked.append(("dtcs", dtcs_as_stated(ev)))
    violations = base + [v for _, found in checked for v in found]
    # each claim with what broke it: what every case must show, the case's own checks, and
    # for an attack E2E cannot stop, that it did not succeed
    claims = [{"claim": "always", "violations": base}]
    claims += [{"claim": name, "violations": found} for name, found in checked]
    if case.exposure is not None:
        claims.append({"claim": "not_exposed", "violations": exposed})
    plant = ev.plant or PlantReport(rate_hz=cfg.rate_hz)
    detections, timed, reaction, recovery = _accounts(ev, plant, outcome["restarted"])
    latency = ev.controller.latency
    lost_at, regained_at = plant.abs_lost_at_s, plant.abs_regained_at_s
    if ev.kill_episode is not None:  # the kill's loss and recovery, not an earlier stall's
        lost_at, regained_at = ev.kill_episode["lost_at_s"], ev.kill_episode["regained_at_s"]
    ctrl_raw = outcome["controller"] or {}
    return {
        "fault": case.name,
        "description": case.fault,
        "detected": bool(detections),
        "detection": "; ".join(detections) or "not detected",
        "detection_ms": _detection_ms(ev, timed),
        "reaction": "; ".join(reaction) or "none needed",
        "recovery": "; ".join(recovery) or "-",
        "bd_ratio": (outcome["plant"] or {}).get("bd_ratio"),
        "bd_ratio_base_braking": ev.bd_ratio_base_braking if outcome["plant"] else None,
        "wheel_lock": (outcome["plant"] or {}).get("wheel_lock"),
        "frames_rejected": ev.frames_rejected,
        "logger_frames_lost": ev.logger_frames_lost,
        "logger_frames": log.get("frames", 0),
        "logger_lost_by": lost_by,
        "warning_lamp_frames": ev.warning_lamp_frames,
        "sensor_silence_max_ms": ev.sensor_silence_max_ms,
        "host_steal_pct": outcome["host_steal_pct"],
        "controller_latency_us": {
            "p50_us": latency.p50_us,
            "p99_us": latency.p99_us,
            "max_us": latency.max_us,
            "count": latency.count if ctrl_raw else None,
        },
        "missed_commands_pct": ev.missed_commands_pct,
        "rejections": {
            "controller": {k: v for k, v in ev.controller.rejections.items() if v},
            "plant": {k: v for k, v in plant.rejections.items() if v},
        },
        "abs_lost_at_s": lost_at,
        "abs_regained_at_s": regained_at,
        "kill_episode": ev.kill_episode,
        "restart_margin_s": ev.restart_margin_s,
        "failures": list(ev.failures),
        "nodes": {k: outcome[k] for k in ("controller", "gateway", "third_node")}
        | {"plant": (outcome["plant"] or {}).get("plant") or {}},
        # a replay or kill case whose premise the host broke is reported, not judged (checks.py)
        "not_judged": _not_judged(ev),
        "holds": not violations,
        "violations": violations,
        "claims": claims,
        # an attack that succeeded where the contract has no defence: reported, never a pass
        "exposed": exposed,
        "timing_misses": timing_misses(ev),
        "dtcs": ev.dtcs,
    }
