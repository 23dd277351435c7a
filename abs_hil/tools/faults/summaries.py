"""What the campaign's verdicts read: the nodes' own summaries as typed records, and the
evidence of one case. The nodes print JSON; these are parsed from it once, so a verdict
names a field, never a dict key."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from plant_emulator.sensors import SensorFault


def _max_us(histogram: dict | None) -> float:
    return float((histogram or {}).get("max_us") or 0.0)


@dataclass(frozen=True)
class Latency:
    """A node's latency histogram summary [us] (None where nothing was measured)."""

    p50_us: float | None = None
    p99_us: float | None = None
    max_us: float | None = None
    count: int = 0

    @classmethod
    def from_summary(cls, d: dict | None) -> Latency:
        d = d or {}
        return cls(d.get("p50_us"), d.get("p99_us"), d.get("max_us"), d.get("count") or 0)


@dataclass(frozen=True)
class PlantReport:
    """The plant node's summary (``abs-hil plant --format json``, its ``plant`` object)."""

    rate_hz: float
    steps: int = 0
    command_timeout_s: float | None = None
    abs_lost_at_s: float | None = None
    abs_regained_at_s: float | None = None
    fallback_detection_s: float | None = None
    fallback_episodes: int = 0
    fallbacks: tuple[dict, ...] = ()
    base_braking_cycles: int = 0
    missing_commands: int = 0
    stale_commands: int = 0
    valid_commands: int = 0  # passed the codec, applied or too old to be
    rejections: dict[str, int] = field(default_factory=dict)
    rejected_total: int = 0
    lateness_max_us: float = 0.0
    frames_sent: int = 0
    receive_drops: int | None = None  # the kernel's, its receive buffer full (None: not told)
    slipped_s: float = 0.0  # how far its schedule slipped behind the wall clock (overruns)
    secoc: dict | None = None  # its SecOC verifier's account (None: no SecOC)

    @classmethod
    def from_summary(cls, d: dict) -> PlantReport:
        return cls(
            rate_hz=d["rate_hz"],
            steps=d.get("steps", 0),
            command_timeout_s=d.get("command_timeout_s"),
            abs_lost_at_s=d.get("abs_lost_at_s"),
            abs_regained_at_s=d.get("abs_regained_at_s"),
            fallback_detection_s=d.get("fallback_detection_s"),
            fallback_episodes=d.get("fallback_episodes", 0),
            fallbacks=tuple(d.get("fallbacks") or ()),
            base_braking_cycles=d.get("base_braking_cycles", 0),
            missing_commands=d.get("missing_commands", 0),
            stale_commands=d.get("stale_commands", 0),
            valid_commands=d.get("valid_commands", 0),
            rejections=dict(d.get("rejections") or {}),
            rejected_total=d.get("rejected_total", 0),
            lateness_max_us=_max_us(d.get("lateness")),
            frames_sent=d.get("frames_sent", 0),
            receive_drops=d.get("receive_drops"),
            slipped_s=d.get("slipped_s", 0.0),
            secoc=d.get("secoc"),
        )

    @property
    def fell_back(self) -> bool:
        return self.abs_lost_at_s is not None


@dataclass(frozen=True)
class ControllerReport:
    """The controller service's summary (``abs-hil controller --format json``)."""

    watchdog_s: float = 0.0
    passive_episodes: int = 0
    detection_max_us: float = 0.0  # the watchdog's trips: silence until passive
    detection_own_max_us: float = 0.0  # the same less the host's late wake-ups
    rejections: dict[str, int] = field(default_factory=dict)
    rejected_total: int = 0
    frames_lost_by_counter: int = 0
    foreign_sender_on_command_ids: int = 0
    latency: Latency = field(default_factory=Latency)
    held_frames: int = 0
    incomplete_cycles: int = 0
    too_old_to_answer: int = 0  # cycles the host had queued past the counter's span: left unanswered by design
    runs_started: int = 0
    frames_sent: int = 0
    commands_sent: int = 0
    receive_drops: int | None = None  # the kernel's, its receive buffer full (None: not told)
    wheel_sensor_lost_at_s: tuple[float | None, ...] = (None,) * 4  # its sensor monitoring's verdicts
    inertial_fault_at_s: float | None = None
    receives: dict[str, int] = field(default_factory=dict)  # the messages its receive filters take, by ID
    run_control_rejected: dict[str, int] = field(default_factory=dict)  # RunControl frames turned away, by cause
    control_period_s: float = 0.0
    driver_demand_stale_episodes: int = 0
    resynchronised_cycles: int = 0  # cycles whose clock the timestamps set, past the counter's span
    clock_s: float = 0.0  # the ECU's clock at its last sensor cycle
    secoc: dict | None = None  # its SecOC verifier's account (None: no SecOC)

    @classmethod
    def from_summary(cls, d: dict | None) -> ControllerReport:
        d = d or {}
        return cls(
            watchdog_s=d.get("watchdog_s", 0.0),
            passive_episodes=d.get("passive_episodes", 0),
            detection_max_us=_max_us(d.get("watchdog_detection")),
            detection_own_max_us=_max_us(d.get("watchdog_detection_own")),
            rejections=dict(d.get("rejections") or {}),
            rejected_total=d.get("rejected_total", 0),
            frames_lost_by_counter=d.get("frames_lost_by_counter", 0),
            foreign_sender_on_command_ids=d.get("foreign_sender_on_command_ids", 0),
            latency=Latency.from_summary(d.get("latency")),
            held_frames=d.get("held_frames", 0),
            incomplete_cycles=d.get("incomplete_cycles", 0),
            too_old_to_answer=d.get("too_old_to_answer", 0),
            runs_started=d.get("runs_started", 0),
            frames_sent=d.get("frames_sent", 0),
            commands_sent=d.get("commands_sent", 0),
            receive_drops=d.get("receive_drops"),
            wheel_sensor_lost_at_s=tuple(
                (d.get("sensor_monitoring") or {}).get("wheel_sensor_lost_at_s") or (None,) * 4
            ),
            inertial_fault_at_s=(d.get("sensor_monitoring") or {}).get("inertial_fault_at_s"),
            receives=dict(d.get("receives") or {}),
            run_control_rejected=dict(d.get("run_control_rejected") or {}),
            control_period_s=d.get("control_period_s", 0.0),
            driver_demand_stale_episodes=(d.get("driver_demand") or {}).get("stale_episodes", 0),
            resynchronised_cycles=(d.get("resynchronised_after_silence") or {}).get("cycles", 0),
            clock_s=d.get("clock_s", 0.0),
            secoc=d.get("secoc"),
        )


@dataclass(frozen=True)
class ThirdNodeReport:
    """A third node's summary (``abs-hil inject --on-... --format json``)."""

    kind: str
    sent: dict[str, int] = field(default_factory=dict)
    sent_total: int = 0
    replay_age_max_ms: float = 0.0

    @classmethod
    def from_summary(cls, d: dict) -> ThirdNodeReport:
        return cls(d["kind"], dict(d.get("sent") or {}), d.get("sent_total", 0), d.get("replay_age_max_ms") or 0.0)

    def sent_of(self, names: set[str] | tuple[str, ...]) -> int:
        """Frames it sent of these messages."""
        return sum(n for name, n in self.sent.items() if name in names)


@dataclass(frozen=True)
class GatewayReport:
    """The gateway's summary (``abs-hil inject --a-... --b-... --format json``)."""

    a_to_b: dict[str, int] = field(default_factory=dict)
    b_to_a: dict[str, int] = field(default_factory=dict)
    corrupted_ids: dict[str, dict[str, int]] = field(default_factory=dict)  # per direction, per hex ID

    @classmethod
    def from_summary(cls, d: dict) -> GatewayReport:
        return cls(dict(d.get("a_to_b") or {}), dict(d.get("b_to_a") or {}), dict(d.get("corrupted_ids") or {}))

    def corrupted_of(self, direction: str, frame_ids: set[int]) -> int:
        """Frames it corrupted in one direction (``a_to_b``, ``b_to_a``) with these IDs."""
        return sum(n for key, n in self.corrupted_ids.get(direction, {}).items() if int(key, 16) in frame_ids)


@dataclass(frozen=True)
class CaseEvidence:
    """Everything one case's verdict is judged on: the nodes' reports, the bus log's witness,
    the logger's count, the stop's KPIs and the campaign's own settings."""

    rate_hz: float
    timeout_cycles: int
    plant: PlantReport | None
    controller: ControllerReport = field(default_factory=ControllerReport)
    controller_reported: bool = True
    third_node: ThirdNodeReport | None = None
    third_node_rate_hz: float | None = None  # what the case asked of it
    gateway: GatewayReport | None = None
    kill: str | None = None  # "plant" or "controller"
    kill_episode: dict[str, Any] | None = None  # the plant's fallback that a controller kill caused
    restart_margin_s: float | None = None  # a restarted controller served this long before the stop ended
    bd_ratio: float = 1.0
    bd_ratio_base_braking: float = 1.0
    wheel_lock: bool = False
    frames_rejected: int = 0
    missed_commands_pct: float = 0.0
    warning_lamp_frames: int = 0  # the bus log's ControllerStatus frames with the lamp on
    sensor_silence_max_ms: float = 0.0  # the bus log's longest plant silence within a run
    sensor_faults: tuple[SensorFault, ...] = ()  # what the case did to the plant's sensors
    max_lock_s: float = 0.0  # the longest time one wheel stayed locked
    abs_off_frames: int = 0  # the bus log's AbsVehicleEstimate frames saying ABS is off
    logger_frames_lost: int = 0
    logger_error: str | None = None
    failures: tuple[str, ...] = ()
    dtcs: dict[str, int] = field(default_factory=dict)  # the DTCs the case set, read by a tester
    dtc_error: str | None = None  # why they could not be cleared or read
    expected_dtcs: tuple[str, ...] = ()  # the case's, as fault keys
    clean: bool = False  # the case claims a clean run: it must set no DTC

    @property
    def cycle_ms(self) -> float:
        return 1000.0 / self.rate_hz


def secoc_turned_away(account: dict | None) -> int:
    """Frames a node's SecOC verifier turned away or still holds unproven (0 without SecOC)."""
    if account is None:
        return 0
    return sum(account["rejections"].values()) + account.get("pending", 0)
