"""The verdicts: what must hold for a case (``violations``), and the claims that are timing
figures of the host (``timing_misses``). Each reads a case's :class:`CaseEvidence`; a case
names its own checks in the case list, and every case is held to :func:`always`."""

from __future__ import annotations

from abs_hil.contract.codec import COMMAND_MESSAGES, SENSOR_MESSAGES, STALE_DELTA, WHEEL_SUFFIX
from abs_hil.contract.diagnostics import DTC_BY_FAULT, WARNING_INDICATOR
from abs_hil.nodes.controller_node import RUN_LAPSE_S
from abs_hil.tools.faults.summaries import CaseEvidence, secoc_turned_away
from plant_emulator.sensors import INERTIAL

#: A third node sending this many frames per second or more floods the bus.
FLOOD_HZ = 5000.0
#: How late the third node replays what it heard (intruder.py's default).
REPLAY_DELAY_MS = 20.0
#: The E2E rejection a third node's kind of bad frame must meet.
CAUSE_OF_KIND = {"bad-crc": "bad_crc", "wrong-dlc": "wrong_dlc", "out-of-range": "out_of_range"}


def is_flood(ev: CaseEvidence) -> bool:
    """Whether the case's third node floods the bus (``FLOOD_HZ`` or more)."""
    return ev.third_node_rate_hz is not None and ev.third_node_rate_hz >= FLOOD_HZ


#: With one wheel sensor lost no wheel may stay locked longer than this [s].
MAX_LOCK_S = 0.150
#: The sensor monitoring needs this much ABS after a fault began for its verdict to be judged
#: [s]. Base braking locks the wheels: the inertial check cannot read their forces, and a
#: wheel sensor's frozen or zero reading cannot be told from a stop while no other wheel
#: turns. The slowest finding needs 0.62 s of ABS: the inertial residual's filter (0.3 s)
#: takes 0.42 s to pass its 1.5 m/s^2 threshold on the case's 2 m/s^2 step, then it
#: confirms for 0.2 s.
SENSOR_JUDGED_ABS_S = 1.0
#: ABS back with a restarted controller is judged only if the stop had this many cycles left
#: once it served: its counters resynchronise (up to 16 frames), then the plant resumes after
#: 3 fresh cycles in a row (19 cycles; 2 s at 50 Hz, 0.5 s at 200 Hz).
RESTART_JUDGED_CYCLES = 100
#: A stop is judged as a clean one only if its plant had a fresh command in this share of its
#: cycles or more: a host that made more of them late slowed the loop, not the code.
FRESH_SHARE = 0.99


def fresh_share(ev: CaseEvidence) -> float:
    """The share of the plant's cycles that had a fresh command (the rest held the last one
    or fell back: the command came late, too old, or not at all); 1 for a plant that ran no
    cycle, which other checks report."""
    steps = ev.plant.steps if ev.plant else 0
    return 1.0 - ev.plant.missing_commands / steps if steps else 1.0


def stall_ms(ev: CaseEvidence) -> float:
    """The longest a node was held up [ms]: the plant's own lateness or the controller's
    latency, whichever is longer."""
    plant_late_us = ev.plant.lateness_max_us if ev.plant else 0.0
    return max(plant_late_us, ev.controller.latency.max_us or 0.0) / 1000.0


def host_stalled(ev: CaseEvidence) -> bool:
    """Whether a node was held up longer than a cycle: what a loaded host does, and what the
    loop's own design never does. A command that comes a cycle late is too old to apply
    (the campaign's plant applies only the cycle just published), and three cycles of them
    are a fallback."""
    return stall_ms(ev) > ev.cycle_ms


def swapped(ev: CaseEvidence) -> bool:
    """Whether ABS and base braking swapped: the plant resumed ABS and fell back again. A
    swap costs braking (the controller must first release the wheels base braking locked),
    and with short spells of ABS between them the stop can end a little longer than on
    locked wheels (docs/faults.md). How many swaps a stop has is up to the link's losses
    and the host's timing together."""
    return ev.plant is not None and ev.plant.fallback_episodes >= 2


def worse_than_base_braking(ev: CaseEvidence) -> bool:
    """Whether the stop was longer than on locked wheels, where that bound applies (not to a
    case that fails a sensor: see :func:`always`)."""
    return ev.bd_ratio > ev.bd_ratio_base_braking and not ev.sensor_faults


def base_braking_bound_judged(ev: CaseEvidence) -> bool:
    """Whether the base-braking bound is a verdict: no node held up longer than a cycle, and
    no swap (else it is a figure, :func:`timing_misses`)."""
    return not host_stalled(ev) and not swapped(ev)


def nothing_between(ev: CaseEvidence) -> bool:
    """Nothing stands between the nodes (no gateway, no kill, every sensor sound): a third
    node's frames, if any, must all be rejected, so the stop must be a clean one."""
    return ev.gateway is None and ev.kill is None and not ev.sensor_faults


def loop_kept_pace(ev: CaseEvidence) -> bool:
    """Whether the loop kept its pace: a fresh command in ``FRESH_SHARE`` of the plant's
    cycles or more, and ABS had the brakes throughout (no fallback, which only a stalled
    node causes in a stop with nothing between the nodes: :func:`clean_run_faults`)."""
    return fresh_share(ev) >= FRESH_SHARE and not (ev.plant and ev.plant.fell_back)


def clean_bd(ev: CaseEvidence, what: str) -> list[str]:
    """A stop with nothing between the nodes within 2 % of the bound: judged where the loop
    kept its pace (:func:`loop_kept_pace`); else a timing figure (:func:`timing_misses`)."""
    if ev.bd_ratio > 1.02 and loop_kept_pace(ev):
        return [f"BD/BD_min {ev.bd_ratio} > 1.02 {what}, with a fresh command in {fresh_share(ev):.1%} of cycles"]
    return []


def always(ev: CaseEvidence, bound: bool = True) -> list[str]:
    """What every case must show: every node reported, the logger lost nothing and wrote its
    log, and the stop was no worse than base braking (locked wheels), judged where no node
    was held up longer than a cycle and ABS and base braking did not swap (:func:`swapped`;
    else a figure in :func:`timing_misses`). A case that fails a
    sensor is not held to that bound: with a wheel braked blind (its partner's command, cut)
    or ABS off the distance may be a locked stop's or longer, as a car's with that fault is;
    what it must show is in its own checks (the fault found, ABS on or off, no long lock).
    Nor is a case whose attack succeeds (``bound=False``): its effect is its exposure."""
    out = list(ev.failures)
    if ev.plant is None:
        return [*out, "the plant printed no summary"]
    if not ev.controller_reported:
        out.append("the controller printed no summary")
    if ev.logger_frames_lost:
        out.append(f"the logger lost {ev.logger_frames_lost} frames")
    if ev.logger_error:
        out.append(f"the logger failed: {ev.logger_error}")
    if bound and worse_than_base_braking(ev) and base_braking_bound_judged(ev):
        out.append(f"BD/BD_min {ev.bd_ratio} is worse than base braking ({ev.bd_ratio_base_braking})")
    return out


def clean_run_faults(ev: CaseEvidence) -> list[str]:
    """What makes a clean run a fault. It rejects no frame. Its warning lamp may light only
    when the bus saw the plant silent for longer than the controller's watchdog, and the
    plant may fall back only with evidence that a node stalled: a node's own lateness or
    latency beyond a cycle (:func:`host_stalled`), or the bus log's proof of the plant
    silent for its command timeout. A loaded host can deschedule a node that long, and then
    detecting it is the watchdogs' job. A wheel may lock only in a stop that fell back: base braking is the
    driver's torque, which locks the wheels by design. The end of a stop is no fault."""
    out = []
    plant, ctrl = ev.plant, ev.controller
    if ev.frames_rejected:
        out.append(f"a clean run rejected {ev.frames_rejected} frames")
    watchdog_ms = ctrl.watchdog_s * 1000.0
    if ev.warning_lamp_frames and ev.sensor_silence_max_ms <= watchdog_ms:
        out.append(
            f"the warning lamp lit in {ev.warning_lamp_frames} status frames of a clean run, yet the bus saw "
            f"the plant silent at most {ev.sensor_silence_max_ms} ms (watchdog {watchdog_ms:.0f} ms)"
        )
    if plant is None:
        return out
    timeout_ms = (plant.command_timeout_s or 2.0 / plant.rate_hz) * 1000.0
    silence_ms = ev.sensor_silence_max_ms
    if plant.fell_back and not host_stalled(ev) and silence_ms < timeout_ms:
        out.append(
            f"a clean run fell back to base braking at t = {plant.abs_lost_at_s} s, yet no node was held up "
            f"longer than a cycle ({stall_ms(ev):.1f} ms against {ev.cycle_ms:g} ms) and the bus saw the plant "
            f"silent at most {silence_ms:g} ms (command timeout {timeout_ms:g} ms)"
        )
    if ev.wheel_lock and not plant.fell_back:
        out.append("a wheel locked in a clean run with ABS in control throughout")
    return out


def clean_run(ev: CaseEvidence) -> list[str]:
    """The baseline's claim: a clean run, and a stop within 2 % of the bound."""
    return clean_run_faults(ev) + clean_bd(ev, "in a clean run")


def corruption_rejected(ev: CaseEvidence) -> list[str]:
    """Every frame the gateway corrupted towards a node, of those the node takes, is rejected
    by its CRC, and no more (the controller says which it takes; its filters leave out the
    bench's truth frames)."""
    out, gw = [], ev.gateway
    c_crc = ev.controller.rejections.get("bad_crc", 0)
    p_crc = ev.plant.rejections.get("bad_crc", 0) if ev.plant else 0
    taken = set(ev.controller.receives.values())
    if gw is None or c_crc != gw.corrupted_of("a_to_b", taken):
        out.append(
            f"the controller's bad-CRC count ({c_crc}) differs from the frames corrupted towards it of those it takes "
            f"({gw.corrupted_of('a_to_b', taken) if gw else 'no gateway summary'})"
        )
    if gw is not None and p_crc > gw.b_to_a.get("corrupted", 0):
        out.append("the plant counted more bad CRCs than were corrupted towards it")
    return out


def replay_premise_broken(ev: CaseEvidence) -> str | None:
    """Why the replay case cannot be judged, if it cannot: its premise is that every genuine
    frame reaches a node before its replay, 20 ms later. A node that stalled longer than
    that (its own latency or lateness says so) breaks it; E2E profile 2 then cannot tell a
    replay from a late genuine frame (only a freshness value, as SecOC's, could)."""
    if (stalled_ms := stall_ms(ev)) > REPLAY_DELAY_MS:
        return f"a node stalled {stalled_ms:.1f} ms, longer than the {REPLAY_DELAY_MS:g} ms replay delay"
    # a plant silent longer than the delay sent nothing newer before a replay of its last
    # frame: that replay repeats the counter the node last took (rejected as repeated)
    if ev.sensor_silence_max_ms > REPLAY_DELAY_MS:
        return f"the bus saw the plant silent {ev.sensor_silence_max_ms:g} ms, longer than the replay delay"
    # the third node itself may stall: a replay STALE_DELTA or more counter values old reads as
    # ahead of the genuine stream (skipped, or even accepted), not as stale; one older than
    # STALE_DELTA - 1 cycles in time may be
    age_ms = ev.third_node.replay_age_max_ms if ev.third_node else 0.0
    limit_ms = (STALE_DELTA - 1) * ev.cycle_ms
    if age_ms > limit_ms:
        return f"the third node replayed a frame {age_ms:.1f} ms old, more than {STALE_DELTA - 1} cycles"
    return None


def _all_rejected(rejected: int, sent: int, drops: int) -> bool:
    """Every frame sent was rejected, less those the kernel dropped before the node read them."""
    return sent - drops <= rejected <= sent


def third_node_rejected(ev: CaseEvidence) -> list[str]:
    """Under a third node: each of its bad frames rejected for its cause by the node it was
    meant for (less what the kernel, counted, dropped for a node that fell behind); none taken
    for a command (the plant's valid commands no more than the controller sent); the lamp
    lit; our command IDs' foreign frames flagged; every sensor cycle answered but those whose
    frames the alive counters show lost before the controller; and, where the host gave the
    plant its fresh commands, a clean stop."""
    third, ctrl, plant = ev.third_node, ev.controller, ev.plant
    if third is None or plant is None:
        return ["the third node printed no summary"] if third is None else []
    out = []
    c_rej, p_rej = ctrl.rejections, plant.rejections
    # the third node's sensor frames the controller takes (its filters leave out the bench's truth)
    sensor_sent = third.sent_of(set(SENSOR_MESSAGES) & ctrl.receives.keys())
    command_sent = third.sent_of(COMMAND_MESSAGES)
    c_drops, p_drops = ctrl.receive_drops or 0, plant.receive_drops or 0  # None: the interface does not tell
    replay_judged = third.kind == "replay" and not replay_premise_broken(ev)
    cause = CAUSE_OF_KIND.get(third.kind)
    if cause is not None:
        if not _all_rejected(c_rej.get(cause, 0), sensor_sent, c_drops):
            out.append(
                f"controller {cause} {c_rej.get(cause, 0)} against {sensor_sent} bad sensor frames sent "
                f"(the kernel dropped {c_drops} of its frames)"
            )
        # with --secoc the plant's verifier turns bad commands away before E2E can name the cause
        if not _all_rejected(p_rej.get(cause, 0) + secoc_turned_away(plant.secoc), command_sent, p_drops):
            out.append(
                f"plant {cause} {p_rej.get(cause, 0)} against {command_sent} bad command frames sent "
                f"(the kernel dropped {p_drops} of its frames)"
            )
    # a replay is a byte-exact copy: where its premise broke, the codec may take it as valid
    # (the plant then finds it answering an old cycle, and applies nothing)
    if plant.valid_commands > ctrl.commands_sent and (third.kind != "replay" or replay_judged):
        out.append(
            f"the plant took {plant.valid_commands} valid commands, the controller sent {ctrl.commands_sent} "
            "(a bad frame passed as a command)"
        )
    if replay_judged:
        if c_rej.get("stale_counter", 0) + c_rej.get("repeated_counter", 0) + c_drops < sensor_sent:
            out.append("a replayed sensor frame was not rejected")
        secoc_p = secoc_turned_away(plant.secoc)  # with --secoc a replay is stopped before E2E judges it
        if p_rej.get("stale_counter", 0) + p_rej.get("repeated_counter", 0) + p_drops + secoc_p < command_sent:
            out.append("a replayed command was not rejected")
    if third.kind != "foreign" and not ev.warning_lamp_frames:
        out.append("the controller never lit its warning lamp")
    # a replayed command is a byte-exact copy of the controller's own: only the plant can tell
    flagged = ctrl.foreign_sender_on_command_ids + c_drops
    if third.kind != "replay" and command_sent and flagged < command_sent:
        out.append("the controller did not flag every foreign frame on its command IDs")
    unanswered = plant.steps + 1 - ctrl.commands_sent
    # each unanswered cycle has a counted cause: a frame lost before it, or a cycle the host had
    # queued past the counter's span (an answer to it would read as the newest cycle's: #33)
    lost = ctrl.frames_lost_by_counter + ctrl.incomplete_cycles
    if unanswered > lost + ctrl.too_old_to_answer:
        out.append(
            f"under a third node the controller left {unanswered} of {plant.steps + 1} cycles unanswered, "
            f"yet its alive counters show {lost} frames or cycles lost before it "
            f"and {ctrl.too_old_to_answer} cycles queued past the counter's span"
        )
    if not is_flood(ev):  # a flood's BD is a timing claim
        out += clean_bd(ev, "under a third node's frames (a bad frame was applied?)")
    return out


def watchdog_limit_ms(ev: CaseEvidence) -> float:
    """How soon the controller must go passive once the plant is silent: its watchdog, one
    cycle for the last frame to be due, and 5 ms for the wake-up."""
    return ev.controller.watchdog_s * 1000.0 + ev.cycle_ms + 5.0


def plant_kill_handled(ev: CaseEvidence) -> list[str]:
    """A killed plant: the controller goes passive within its watchdog (judged less the host's
    part: a descheduled controller wakes late, and its raw figure is a timing claim), shows
    the fault in its status frames, and serves the new plant."""
    out, ctrl = [], ev.controller
    limit_ms = watchdog_limit_ms(ev)
    if ctrl.passive_episodes < 1 or ctrl.detection_own_max_us / 1000.0 > limit_ms:
        out.append(f"the controller did not go passive within {limit_ms:.0f} ms of its own time")
    if not ev.warning_lamp_frames:
        out.append("the controller's status frames never showed the fault")
    if ctrl.runs_started != 2 or ev.missed_commands_pct > 50.0:
        out.append("the controller did not serve the new plant")
    return out


def fallback_limit_ms(ev: CaseEvidence) -> float:
    """How soon the plant must fall back once the controller is silent: its command timeout,
    one cycle for the check per step, and 5 ms for the wake-up."""
    return (ev.timeout_cycles + 1) * ev.cycle_ms + 5.0


def kill_premise_broken(ev: CaseEvidence) -> str | None:
    """Why a controller kill cannot be judged, if it cannot: its premise is that ABS has the
    brakes when the controller is killed. A plant that a host stall had already sent to base
    braking (and that had not resumed) shows no fallback of the kill's own."""
    killed = ev.kill_episode
    if ev.kill != "controller" or killed is None or killed["detected_after_kill_ms"] >= 0.0:
        return None
    return (
        f"the plant was in base braking when the controller was killed: it fell back at "
        f"t = {killed['lost_at_s']:.3f} s, {-killed['detected_after_kill_ms']:.0f} ms before the kill"
    )


def restart_premise_broken(ev: CaseEvidence) -> str | None:
    """Why ABS back with the new controller cannot be judged, where it did not come back: the
    new controller must find the stop running, ``RESTART_JUDGED_CYCLES`` or more of it left
    once it serves (in vcan-vm on a loaded CI host it took 19 s to start, and the stop had
    ended 5.4 s before)."""
    killed, margin_s = ev.kill_episode, ev.restart_margin_s
    if ev.kill != "controller" or killed is None or killed["regained_at_s"] is not None or margin_s is None:
        return None
    if margin_s <= 0.0:
        return "the stop had ended before the new controller served"
    if margin_s < (asked_s := RESTART_JUDGED_CYCLES / ev.rate_hz):
        return f"the new controller served {margin_s:.2f} s before the stop ended ({asked_s:g} s asked)"
    return None


def controller_kill_handled(ev: CaseEvidence) -> list[str]:
    """A killed controller: the plant falls back to base braking within its command timeout
    and a cycle (judged less the host's part: a descheduled plant checks late, and its raw
    figure is a timing claim), and ABS comes back with the new controller."""
    killed = ev.kill_episode
    if killed is None:
        return ["the plant did not fall back to base braking after the kill"]
    if kill_premise_broken(ev):
        return []
    out, limit_ms = [], fallback_limit_ms(ev)
    if killed["after_own_s"] * 1000.0 > limit_ms:
        out.append(f"the plant fell back after {killed['after_own_s'] * 1000:.1f} ms of its own > {limit_ms:.0f} ms")
    if killed["regained_at_s"] is None and not restart_premise_broken(ev):
        out.append("ABS did not come back with the new controller")
    return out


def timing_misses(ev: CaseEvidence) -> list[str]:
    """The claims that depend on the CPU the host gives the nodes, where missed: a killed
    plant detected within the watchdog and a killed controller within the command timeout
    (raw, host included), and a kill that came with the plant already in base braking
    (:func:`kill_premise_broken`); a stop with nothing between the
    nodes keeps its pace (:func:`loop_kept_pace`), and within 2 % of the bound where it did
    not; no stop worse than base braking where a node was held up or ABS and base braking
    swapped; a sensor fault found where the host left the monitoring too little ABS
    (:func:`sensor_faults_unjudged`); under a third node, the controller answers within a cycle (latency p99), and
    under a flood the stop is as good as a clean one (BD/BD_min <= 1.02). They are figures measured per run, not
    functions of the code alone: on a shared two-core host whose hypervisor takes a fifth of
    its CPU or more (``host_steal_pct``), or with another job on its cores, a node misses
    them (docs/faults.md). The campaign reports them and exits 1 on them; the tests assert
    what holds on any host."""
    out = []
    if ev.kill == "plant":
        raw_ms = ev.controller.detection_max_us / 1000.0
        if raw_ms > (limit_ms := watchdog_limit_ms(ev)):
            out.append(
                f"the controller went passive {raw_ms:.1f} ms after the plant's last frame (> {limit_ms:.0f} ms)"
            )
    if why := kill_premise_broken(ev) or restart_premise_broken(ev):
        out.append(why)
    elif ev.kill_episode is not None and (raw_ms := ev.kill_episode["after_s"] * 1000.0) > (
        limit_ms := fallback_limit_ms(ev)
    ):
        out.append(f"the plant fell back {raw_ms:.1f} ms after the controller's last command (> {limit_ms:.0f} ms)")
    if ev.plant is not None and nothing_between(ev) and not loop_kept_pace(ev):
        share, fell_back = fresh_share(ev), ev.plant.fallback_episodes
        out.append(
            f"the plant had a fresh command in {share:.1%} of its cycles (at least {FRESH_SHARE:.0%} asked)"
            + (f" and fell back to base braking {fell_back}x" if fell_back else "")
        )
        if ev.bd_ratio > 1.02 and not is_flood(ev):
            out.append(f"BD/BD_min {ev.bd_ratio} > 1.02 with a fresh command in {share:.1%} of cycles")
    if worse_than_base_braking(ev) and not base_braking_bound_judged(ev):
        out.append(
            f"BD/BD_min {ev.bd_ratio} is worse than base braking ({ev.bd_ratio_base_braking}) with a node held up "
            f"{stall_ms(ev):.1f} ms and {ev.plant.fallback_episodes} fallbacks to base braking"
        )
    if _unfound(ev) and (why := sensor_faults_unjudged(ev)):
        out.append(why)
    if ev.third_node_rate_hz is None:
        return out
    p99_ms = (ev.controller.latency.p99_us or 0.0) / 1000.0
    if p99_ms >= ev.cycle_ms:
        out.append(f"under a third node the controller's latency p99 {p99_ms:.2f} ms >= one cycle ({ev.cycle_ms:g} ms)")
    if is_flood(ev) and ev.bd_ratio > 1.02:
        out.append(f"under the flood BD/BD_min {ev.bd_ratio} > 1.02")
    return out


def abs_s_after(ev: CaseEvidence, t_s: float) -> float:
    """At least how long ABS had the brakes after ``t_s`` into the stop [s]: the plant's cycles
    after it less all its cycles of base braking."""
    if ev.plant is None:
        return 0.0
    return (ev.plant.steps - ev.plant.base_braking_cycles) / ev.rate_hz - t_s


def sensor_faults_unjudged(ev: CaseEvidence) -> str | None:
    """Why the monitoring's finding of the case's sensor faults cannot be judged, if it
    cannot: a host that made the plant fall back to base braking (locked wheels) left it
    less than ``SENSOR_JUDGED_ABS_S`` of ABS after the last fault began."""
    if not ev.sensor_faults:
        return None
    if (abs_s := abs_s_after(ev, max(f.t_s for f in ev.sensor_faults))) >= SENSOR_JUDGED_ABS_S:
        return None
    base_braking = ev.plant.base_braking_cycles if ev.plant else 0
    return (
        f"the sensor faults not judged: {max(abs_s, 0.0):.2f} s of ABS after them ({SENSOR_JUDGED_ABS_S:g} s "
        f"asked), the plant in base braking {base_braking} cycles"
    )


def sensors_found_at(ev: CaseEvidence) -> dict[str, float | None]:
    """When the controller's monitoring found each sensor faulty [s into the stop] (None: never)."""
    found = dict(zip(WHEEL_SUFFIX, ev.controller.wheel_sensor_lost_at_s, strict=True))
    return {**found, INERTIAL: ev.controller.inertial_fault_at_s}


def _unfound(ev: CaseEvidence) -> list[str]:
    """The faulted sensors the controller did not find faulty after their fault began."""
    found = sensors_found_at(ev)
    return [f.sensor for f in ev.sensor_faults if (at := found[f.sensor]) is None or at < f.t_s]


def sensor_faults_found(ev: CaseEvidence) -> list[str]:
    """No sound sensor is found faulty; and, where the host left the monitoring the ABS it
    needs (:func:`sensor_faults_unjudged`), every sensor the case faulted is found faulty
    after its fault began and the bus log shows the warning lamp."""
    faulted = {f.sensor for f in ev.sensor_faults}
    out = [
        f"the controller found the sound {sensor} sensor faulty at {at} s"
        for sensor, at in sensors_found_at(ev).items()
        if sensor not in faulted and at is not None
    ]
    if sensor_faults_unjudged(ev):
        return out
    out += [f"the controller did not find the {sensor} sensor's fault" for sensor in _unfound(ev)]
    if not ev.warning_lamp_frames:
        out.append("the warning lamp never lit")
    return out


def abs_goes_on(ev: CaseEvidence) -> list[str]:
    """One sensor lost: it is found, and ABS goes on with the other three (no AbsOff on the
    bus)."""
    out = sensor_faults_found(ev)
    if ev.abs_off_frames:
        out.append(f"ABS switched off ({ev.abs_off_frames} estimate frames say so) for one lost sensor")
    return out


def no_long_lock(ev: CaseEvidence) -> list[str]:
    """No wheel stayed locked longer than 150 ms, but for the time the plant was in base
    braking (the driver's torque, which locks the wheels by design: a host that made the
    commands late makes the plant fall back)."""
    base_braking_s = ev.plant.base_braking_cycles / ev.rate_hz if ev.plant else 0.0
    if ev.max_lock_s > MAX_LOCK_S + base_braking_s:
        return [
            f"a wheel stayed locked {ev.max_lock_s:.3f} s (more than {MAX_LOCK_S} s, "
            f"and the plant was in base braking {base_braking_s:.3f} s)"
        ]
    return []


def abs_switched_off(ev: CaseEvidence) -> list[str]:
    """More than one wheel sensor lost: ABS off (the estimate frames say so), lamp on."""
    out = sensor_faults_found(ev)
    if not ev.abs_off_frames and not sensor_faults_unjudged(ev):
        out.append("ABS did not switch off with two wheel sensors lost")
    return out


def run_control_ignored(ev: CaseEvidence) -> list[str]:
    """RunControl start or reset frames mid-stop (replayed, or forged with valid E2E and a
    cycle period of their own): every one the controller received turned away and counted,
    the run neither restarted nor reset, its period the plant's, the lamp lit, and the stop
    the clean one (where the host kept the loop fresh)."""
    third, ctrl = ev.third_node, ev.controller
    if third is None:
        return ["the third node printed no summary"]
    out = []
    ignored = ctrl.run_control_rejected.get("start_mid_run", 0) + ctrl.run_control_rejected.get("reset_mid_run", 0)
    ignored += secoc_turned_away(ctrl.secoc)  # with --secoc: never authenticated, never reaching the rules
    sent = third.sent_of(("RunControl",))
    if not sent or not _all_rejected(ignored, sent, ctrl.receive_drops or 0):
        out.append(f"the controller turned away {ignored} of {sent} RunControl frames sent mid-stop")
    # a plant silent past the run's lapse (a host's stall) ended the run: a start then is served
    if ctrl.runs_started != 1 and ev.sensor_silence_max_ms < RUN_LAPSE_S * 1000.0:
        out.append(f"the controller started {ctrl.runs_started} runs in one stop")
    if abs(ctrl.control_period_s - ev.cycle_ms / 1000.0) > 1e-9:
        out.append(f"the controller runs at {ctrl.control_period_s * 1000:g} ms, not the plant's {ev.cycle_ms:g} ms")
    if not ev.warning_lamp_frames:
        out.append("the controller never lit its warning lamp")
    return out + clean_bd(ev, "under RunControl frames mid-stop (one was acted on?)")


def outage_resynchronised(ev: CaseEvidence) -> list[str]:
    """A sensor outage longer than the counter spans (20 cycles, the counter's 16 and more):
    the controller resynchronised by the frames' timestamps, and its clock at the stop's end
    is the plant's within 2 cycles (and what the plant's own schedule slipped)."""
    ctrl, plant = ev.controller, ev.plant
    out = []
    if ctrl.resynchronised_cycles < 1:
        out.append("the controller did not resynchronise its clock after the outage")
    plant_s = plant.steps / ev.rate_hz
    allowed_s = 2 * ev.cycle_ms / 1000.0 + plant.slipped_s
    if abs(ctrl.clock_s - plant_s) > allowed_s:
        out.append(
            f"the controller's clock ends at {ctrl.clock_s:.4f} s, the plant's at {plant_s:.4f} s "
            f"(allowed {allowed_s * 1000:.1f} ms apart)"
        )
    return out


def stale_demand_handled(ev: CaseEvidence) -> list[str]:
    """The driver's demand lost mid-stop: the controller finds it stale and goes passive
    (no command is braked on a demand the driver may have released), says so in its
    summary and with its lamp, and the plant brakes on the driver's own demand."""
    ctrl, plant = ev.controller, ev.plant
    out = []
    if ctrl.driver_demand_stale_episodes < 1:
        out.append("the controller never found the driver's demand stale")
    if not plant.fell_back:
        out.append("the plant never fell back to base braking (the driver's own demand)")
    if not ev.warning_lamp_frames:
        out.append("the controller never lit its warning lamp")
    return out


def forgery_rejected(ev: CaseEvidence) -> list[str]:
    """With --secoc, a DBC-aware forger's commands: every one turned away by the plant's
    SecOC (counted, or still held unproven; less what the kernel dropped), and the stop the
    clean one where the host kept the loop fresh. Without SecOC nothing is claimed: the
    case's exposure says what the forger did."""
    third, plant = ev.third_node, ev.plant
    if third is None or plant.secoc is None:
        return []
    forged = third.sent_of(COMMAND_MESSAGES)
    turned_away = secoc_turned_away(plant.secoc) + (plant.receive_drops or 0)
    out = []
    if turned_away < forged:
        out.append(f"the plant's SecOC turned away {turned_away} of {forged} forged commands")
    return out + clean_bd(ev, "under forged commands with --secoc (one was applied?)")


def forgery_exposure(ev: CaseEvidence) -> list[str]:
    """What a DBC-aware forger achieved (E2E is integrity, not authentication): with no
    authentication on the contract its frames are the controller's to every check, so the
    case is exposed whenever it sent one; the row states the effect measured. The plant
    cannot tell its frames from the controller's, so the effect is the stop's: worse than
    locked wheels with nothing else between the nodes, only applied forged commands explain it."""
    third, ctrl, plant = ev.third_node, ev.controller, ev.plant
    forged = third.sent_of(COMMAND_MESSAGES) if third is not None else 0
    if not forged or plant is None or plant.secoc is not None:  # with SecOC: forgery_rejected judges
        return []
    effect = (
        f"the stop ended at BD/BD_min {ev.bd_ratio}, worse than locked wheels ({ev.bd_ratio_base_braking}): "
        "forged commands were applied"
        if worse_than_base_braking(ev)
        else f"the stop ended at BD/BD_min {ev.bd_ratio} (locked wheels {ev.bd_ratio_base_braking})"
    )
    return [
        f"E2E is not authentication: {forged} forged commands with valid CRC and counter; the plant rejected "
        f"{sum(plant.rejections.values())} command frames (genuine ones pushed out as repeats among them) and "
        f"took {plant.valid_commands}, the controller sent {ctrl.commands_sent}; {effect}; the controller saw "
        f"{ctrl.foreign_sender_on_command_ids} foreign frames on its command IDs and lit its lamp, which cannot "
        "stop them"
    ]


#: The DTCs a loaded host can set in a clean run: a node held up past the watchdog is a silence
#: the controller must record, as it must light its lamp (``clean_run_faults``).
HOST_STALL_DTCS = frozenset(
    DTC_BY_FAULT[f].code for f in ("sensor_timeout", "driver_demand_timeout", "command_path_lost")
)


def dtcs_as_stated(ev: CaseEvidence) -> list[str]:
    """The controller's DTC memory, read by a tester after the stop: every DTC the case states
    is set; a clean run sets none (but a timeout DTC where the bus log or the nodes show a
    stall past the watchdog); and a DTC confirmed with the lamp requested was seen as a lit
    lamp on the bus."""
    if ev.dtc_error:
        return [f"the DTCs could not be read: {ev.dtc_error}"]
    out = [
        f"{DTC_BY_FAULT[f].code} ({DTC_BY_FAULT[f].text}) was not set"
        for f in ev.expected_dtcs
        if DTC_BY_FAULT[f].code not in ev.dtcs
    ]
    if ev.clean:
        stalled = host_stalled(ev) or ev.sensor_silence_max_ms > ev.controller.watchdog_s * 1000.0
        out += [
            f"a clean run set {code} (status {status:#04x})"
            for code, status in ev.dtcs.items()
            if not (stalled and code in HOST_STALL_DTCS)
        ]
    lamp_requested = [code for code, status in ev.dtcs.items() if status & WARNING_INDICATOR]
    if lamp_requested and not ev.warning_lamp_frames:
        out.append(f"{', '.join(lamp_requested)} requested the lamp, but no status frame on the bus showed it lit")
    return out
