"""``pdg lab capacity``: the most vehicles one guidance service answers in realtime at 10 Hz.

A light load generator plays N vehicles against one real ``pdg service`` subprocess, over zenoh
(embedded peer mode on loopback, one zenoh session for all N, ``session.put`` on each vehicle's
key) or over UDP (a socket per vehicle, as N autopilots on one host would have): each vehicle
does the real handshake (announcement, ACK of MISSION_START) and then replays a recorded
descent of the default law, one state per control sample, in real signed MAVLink 2 frames. The
vehicles' sample phases are spread evenly over the period. Replaying instead of integrating
keeps a vehicle far cheaper than the SITL runtime, and so does making each distinct frame once
with the real :class:`~protocol.codec.Codec` and only stamping it per send (sequence number,
source, signing timestamp, CRC, signature: :class:`~lab.scripted_vehicle.FrameStamper`), and
reading an answer's stamp after checking its CRC and signature without decoding the rest
(:func:`~lab.scripted_vehicle.answer_stamp`). The generator sends each turn's due states in one
batch and then sleeps on its link until an answer arrives or the next state is due.

Each state's latency runs from its publication to the arrival of the setpoint that echoes its
stamp. A state whose answer takes longer than one control sample (or never comes) leaves the
vehicle's freshest setpoint older than ``dt`` at the next sample boundary, where
:func:`sim_vehicle.failsafe.select_mode` leaves GUIDED: that is a failsafe trigger.

N passes when p99 latency < ``p99_limit_ms`` and no failsafe triggers; the search doubles N
until it fails (or reaches ``max_n``), then bisects. Every N gets a fresh service process.

The floor beside it (:func:`measure_floor_n`, in the same run): the same generator at the
capacity N against a bare fan-out echo written on zenoh's API alone (or a bare UDP echo,
:mod:`lab.raw_baselines`), which sends every state straight back: its latency, the echo's CPU
and the generator's own CPU per state are what any service on that transport starts from.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Generator, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from lab import raw_baselines
from lab.scripted_vehicle import (
    AnswerCheck,
    FrameStamper,
    FrameTemplate,
    mission_start_ack,
    recorded_descent,
    signing_units,
)
from pdg_errors import ConfigError
from protocol.codec import Codec, split_frames, time_ms
from protocol.dialect.generated import pdg as mav
from protocol.errors import DecodeError
from protocol.fleet_link import FleetLink, Transport, fleet_link, vehicle_names, wait_heard
from protocol.keyfile import write_key
from protocol.links import SERVICE_SYSTEM_ID, shared_key_login
from protocol.messages import Command, CommandAck, CommandResult, Heartbeat, StatusText
from protocol.signing import Signing, generate_key, parse_key
from service.guidance import DEFAULT_LAW
from service.launcher import ServiceProcess, free_port, helper_process, wait_for_line
from sim_vehicle.terminal_output import table_stream, write_json

MAX_SYSTEM_ID = SERVICE_SYSTEM_ID - 1
"""Vehicles use system ids 1..249 (250 is the service)."""
MAX_VEHICLES = MAX_SYSTEM_ID * 255
POLL_S = 0.0005
"""How often ``pdg lab floor``'s player looks for answers (:mod:`lab.transport_floor`); this
module's generator sleeps on its link instead (:meth:`~protocol.fleet_link.FleetLink.wait`)."""
START_TIMEOUT_S = 20.0
TURN_S = 0.0005
"""The generator's turns start at most this often [s]: between two turns it sleeps on its link
(woken by what arrives, or when its next state is due) but never less than this after the
last turn began. A look at an empty zenoh inbox costs two thread switches; a turn per arrival
at a thousand vehicles cost the generator more than the states it sent. An answer is
therefore taken (and timed) up to this long after it came: latencies err long, by at most
this."""
SEND_BATCH = 64
"""Most payloads the generator sends before it looks at what has arrived."""


# --- pure parts ---------------------------------------------------------------------------------


def vehicle_ids(index: int) -> tuple[int, int]:
    """(system id, component id) of vehicle ``index``: system ids 1..249 cycle, the component
    id counts the cycles. Every vehicle is its own (system, component) source, so its state
    halves pair on their own and its signing stream (system, component, link id) is unique."""
    if not 0 <= index < MAX_VEHICLES:
        raise ValueError(f"vehicle index {index} outside 0..{MAX_VEHICLES - 1}")
    return 1 + index % MAX_SYSTEM_ID, 1 + index // MAX_SYSTEM_ID


def slot_time(slot: int, n: int, dt_s: float) -> float:
    """Offset of send slot ``slot`` from the start: slot j is vehicle j mod n's sample j // n,
    so the n vehicles' phases are spread evenly over the period."""
    return slot * dt_s / n


def summarize(latencies_s: list[float | None], dt_s: float) -> dict[str, Any]:
    """Latency figures of the states sent in a window (``None``: never answered)."""
    answered = np.array([x for x in latencies_s if x is not None], dtype=float) * 1e3
    late = sum(1 for x in latencies_s if x is None or x > dt_s)
    count = len(latencies_s)
    pct = (lambda q: float(np.percentile(answered, q))) if answered.size else (lambda q: math.nan)
    return {
        "states": count,
        "unanswered_fraction": (count - answered.size) / count if count else 0.0,
        "p50_ms": pct(50),
        "p99_ms": pct(99),
        "max_ms": float(answered.max()) if answered.size else math.nan,
        "failsafe_triggers": late,
    }


def passes(summary: dict[str, Any], p99_limit_ms: float) -> bool:
    return bool(
        summary["states"] > 0
        and summary["failsafe_triggers"] == 0
        and summary["p99_ms"] < p99_limit_ms
    )


def search(start: int, max_n: int, tolerance: float) -> Generator[int, bool, None]:
    """The N to try: doubling from ``start`` until one fails or ``max_n`` passes, then
    bisection until the bracket is within ``tolerance`` (relative, at least one vehicle).
    Send each N's pass/fail back with ``generator.send(ok)``; the search stops there."""
    lo, hi, n = 0, None, min(start, max_n)
    while True:
        ok = yield n
        if ok:
            lo = n
        else:
            hi = n
        if hi is None:
            if n >= max_n:
                return
            n = min(2 * n, max_n)
        else:
            if hi - lo <= max(1, int(tolerance * max(lo, 1))):
                return
            n = (lo + hi) // 2


# --- the service under test -----------------------------------------------------------------------


def process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# --- the load generator ---------------------------------------------------------------------------

_SETPOINT_ID = mav.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
_STATE_ID = mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED  # a state's first half: what an echo returns
_DECODED_IDS = frozenset({mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_STATUSTEXT})
"""What the generator decodes in full (commands, events); heartbeats and diagnostics it only
counts."""


@dataclass(frozen=True)
class Replay:
    """The frames every replayed vehicle sends, made once by the real Codec: the recorded
    descent's states (one two-frame message per sample) with their stamps, the heartbeats,
    the announcement and the ACK of MISSION_START."""

    states: tuple[tuple[FrameTemplate, ...], ...]
    stamps: tuple[int, ...]
    heartbeat_idle: tuple[FrameTemplate, ...]
    heartbeat_active: tuple[FrameTemplate, ...]
    announcement: tuple[FrameTemplate, ...]
    ack: tuple[FrameTemplate, ...]
    dt_s: float

    @classmethod
    def of_recorded_descent(cls) -> Replay:
        descent = recorded_descent()
        codec = Codec(1, 1)  # the payloads only: each vehicle stamps and signs its own

        def templates(message: Any, target: int = 0) -> tuple[FrameTemplate, ...]:
            frames = codec.encode(message, target_system=target)
            return tuple(FrameTemplate.of(f) for f in frames)

        ack = CommandAck(Command.MISSION_START, CommandResult.ACCEPTED)
        return cls(
            states=tuple(templates(state) for state in descent.states),
            stamps=tuple(time_ms(state.time_s) for state in descent.states),
            heartbeat_idle=templates(Heartbeat(is_guidance=False, active=False)),
            heartbeat_active=templates(Heartbeat(is_guidance=False, active=True)),
            announcement=templates(descent.announcement),
            ack=templates(ack, SERVICE_SYSTEM_ID),
            dt_s=descent.announcement.dt_s,
        )


@dataclass
class _Vehicle:
    index: int
    name: str
    codec: Codec
    """Decodes what the generator decodes in full (the service's commands and events)."""
    stamper: FrameStamper
    started: bool = False
    sample: int = 0
    sent: dict[int, tuple[float, bool]] = field(default_factory=dict)
    """Send time and in-window flag of each state not yet answered, by its ms stamp."""


class LoadGenerator:
    """N replayed vehicles on one :class:`FleetLink`; :meth:`run` plays them in realtime.

    ``echo``: the far end is a bare echo, not a service: every vehicle streams from the start
    (no handshake), and the answer to a state is the state itself, sent back."""

    def __init__(self, fleet: FleetLink, n: int, key: bytes | None, echo: bool = False):
        self.replay = Replay.of_recorded_descent()
        self.dt_s = self.replay.dt_s
        self.n = n
        self.key = key
        self.statustexts = 0
        self.rejected = 0
        """Answers refused (bad CRC or signature, or not decodable)."""
        self.other_frames = 0
        """Frames only counted (heartbeats, diagnostics, acknowledgements)."""
        self.states_sent = 0
        self.fleet = fleet
        self._answers = AnswerCheck(key, frozenset({_STATE_ID if echo else _SETPOINT_ID}))
        self._order: list[_Vehicle] = []
        for i, name in enumerate(vehicle_names(n)):
            system_id, component_id = vehicle_ids(i)
            link_id = system_id % 256
            codec = Codec(system_id, component_id, None if key is None else Signing(key, link_id))
            stamper = FrameStamper(system_id, component_id, key, link_id)
            self._order.append(_Vehicle(i, name, codec, stamper, started=echo))
        self.vehicles = {v.name: v for v in self._order}
        self.latencies: list[float | None] = []

    def _slot(
        self, vehicle: _Vehicle, sample_of_slot: int, in_window: bool, now_units: int, out: list
    ) -> None:
        """One vehicle's turn: re-announce once a second until started, else send a state
        (with a heartbeat once a second). Payloads go to ``out``, sent with the turn's."""
        replay, stamper = self.replay, vehicle.stamper
        if not vehicle.started:
            if sample_of_slot % 10 == 0:
                out.append((vehicle.index, stamper.payload(replay.heartbeat_idle, now_units)))
                out.append((vehicle.index, stamper.payload(replay.announcement, now_units)))
            return
        k = vehicle.sample
        if k >= len(replay.states):
            return  # the recording is flown out
        if k % 10 == 0:
            out.append((vehicle.index, stamper.payload(replay.heartbeat_active, now_units)))
        vehicle.sample = k + 1
        vehicle.sent[replay.stamps[k]] = (time.monotonic(), in_window)
        out.append((vehicle.index, stamper.payload(replay.states[k], now_units)))
        self.states_sent += 1

    def _drain(self) -> None:
        """Take in what has arrived; a setpoint's arrival is when it is taken (conservative)."""
        check = self._answers
        answer_ids, stamp_of = check.msg_ids, check.stamp
        acks: list[tuple[int, bytes]] = []
        for index, payload in self.fleet.drain():
            arrived = time.monotonic()
            vehicle = self._order[index]
            for frame in split_frames(payload):
                msg_id = frame[7] | (frame[8] << 8) | (frame[9] << 16) if len(frame) > 9 else -1
                if msg_id in answer_ids:
                    stamp = stamp_of(frame)
                    if stamp is None:
                        self.rejected += 1
                        continue
                    sent = vehicle.sent.pop(stamp, None)
                    if sent is not None and sent[1]:
                        self.latencies.append(arrived - sent[0])
                elif msg_id in _DECODED_IDS:
                    self._decoded(vehicle, frame, acks)
                else:
                    self.other_frames += 1
        if acks:
            self.fleet.send_many(acks)

    def _decoded(self, vehicle: _Vehicle, frame: bytes, acks: list[tuple[int, bytes]]) -> None:
        try:
            msg = vehicle.codec.decode(frame).message
        except DecodeError:
            self.rejected += 1
            return
        if mission_start_ack(msg) is not None:
            vehicle.started = True
            units = signing_units(time.time())
            acks.append((vehicle.index, vehicle.stamper.payload(self.replay.ack, units)))
        elif isinstance(msg, StatusText):
            self.statustexts += 1

    def run(
        self,
        warmup_s: float,
        window_s: float,
        stop: threading.Event | None = None,
        on_window: Callable[[bool], None] | None = None,
    ) -> list[float | None]:
        """Play the vehicles for ``warmup_s`` then ``window_s`` (or until ``stop``); the
        latencies of the states sent in the window (``None``: unanswered one sample after the
        end). ``on_window(start)`` is called at the window's start and at its end."""
        t0 = time.monotonic()
        begin, end = t0 + warmup_s, t0 + warmup_s + window_s
        slot, window_open = 0, False
        order, fleet, n, dt = self._order, self.fleet, self.n, self.dt_s
        while stop is None or not stop.is_set():
            now = time.monotonic()
            if now >= end + self.dt_s:
                break
            due = t0 + slot_time(slot, n, dt)
            if due <= now and due < end:
                units = signing_units(time.time())
                out: list[tuple[int, bytes]] = []
                while due <= now and due < end:
                    if not window_open and due >= begin:
                        if out:
                            fleet.send_many(out)
                            out = []
                        window_open = True
                        if on_window is not None:
                            on_window(True)
                    self._slot(order[slot % n], slot // n, window_open, units, out)
                    slot += 1
                    due = t0 + slot_time(slot, n, dt)
                    if len(out) >= SEND_BATCH:  # a long burst (a late turn): answers in between
                        fleet.send_many(out)
                        out = []
                        self._drain()
                fleet.send_many(out)
            self._drain()
            spare = now + TURN_S - time.monotonic()
            if spare > 0.0:  # let a turn's worth of answers and slots gather
                time.sleep(spare)
            fleet.wait(min(due, end + self.dt_s) - time.monotonic())
        if on_window is not None and window_open:
            on_window(False)
        self._drain()
        unanswered = sum(1 for v in self._order for _, w in v.sent.values() if w)
        return [*self.latencies, *([None] * unanswered)]


# --- one N, and the search ------------------------------------------------------------------------


@dataclass(frozen=True)
class CapacityConfig:
    max_n: int = 4000
    start_n: int = 100
    window_s: float = 10.0
    warmup_s: float = 3.0
    p99_limit_ms: float = 20.0
    tolerance: float = 0.05
    law: str = DEFAULT_LAW
    sign: bool = True
    transport: Transport = "zenoh"
    json_path: str | None = None
    floor: bool = True
    """Also measure the floor (:func:`measure_floor_n`) at the capacity N."""


@contextlib.contextmanager
def loaded_service(
    n: int,
    workdir: Path,
    sign: bool = True,
    law: str = DEFAULT_LAW,
    transport: Transport = "zenoh",
) -> Iterator[tuple[ServiceProcess, LoadGenerator]]:
    """A fresh service and a generator of ``n`` vehicles connected to it over ``transport``
    (signed with a fresh key in ``workdir`` unless ``sign`` is False). Leaving stops the service
    if it still runs, then closes the generator and its zenoh session."""
    key_file = None
    if sign:
        key_file = workdir / "mavlink.key"
        write_key(key_file)
    key = None if key_file is None else parse_key(key_file.read_text())
    service = ServiceProcess(
        workdir,
        free_port(),
        law=law,
        key_file=key_file,
        signed=key_file is not None,
        transport=transport,
    )
    with contextlib.ExitStack() as stack:
        stack.callback(service.stop)
        service.wait_up()
        login = None if key is None else shared_key_login(key)  # the service's listener asks
        fleet = stack.enter_context(fleet_link(transport, service.port, n, login))
        generator = LoadGenerator(fleet, n, key)
        stack.callback(service.stop)  # stopped before its peers go
        wait_heard(fleet, 20.0)
        yield service, generator


class _Window:
    """CPU marks of the far end's process and of the generator at the window's two ends."""

    def __init__(self, generator: LoadGenerator, pid: int) -> None:
        self._generator, self._pid = generator, pid
        self.marks: dict[str, tuple[float, float, float, int]] = {}

    def __call__(self, start: bool) -> None:
        self.marks["start" if start else "end"] = (
            time.monotonic(),
            process_cpu_s(self._pid),
            time.process_time(),
            self._generator.states_sent,
        )

    def figures(self) -> dict[str, float | None]:
        """The far end's and the generator's CPU (fractions of one core), and the generator's
        CPU per state it sent [us], over the window."""
        (w0, s0, g0, n0), (w1, s1, g1, n1) = self.marks["start"], self.marks["end"]
        return {
            "far_cpu": (s1 - s0) / (w1 - w0),
            "generator_cpu": (g1 - g0) / (w1 - w0),
            "generator_us_per_state": (g1 - g0) / (n1 - n0) * 1e6 if n1 > n0 else None,
        }


def measure_n(n: int, config: CapacityConfig) -> dict[str, Any]:
    """One service process loaded with ``n`` vehicles: latency and CPU figures of the window."""
    with (
        tempfile.TemporaryDirectory(prefix="pdg-capacity-") as tmp,
        loaded_service(n, Path(tmp), config.sign, config.law, config.transport) as (
            service,
            generator,
        ),
    ):
        window = _Window(generator, service.process.pid)
        latencies = generator.run(config.warmup_s, config.window_s, None, window)
        rc, stop_s = service.stop()
        stats = service.stats()
    cpu = window.figures()
    result: dict[str, Any] = {
        "n": n,
        "transport": config.transport,
        **summarize(latencies, generator.dt_s),
    }
    result["started"] = sum(v.started for v in generator.vehicles.values())
    result["service_cpu"] = cpu["far_cpu"]
    result["generator_cpu"] = cpu["generator_cpu"]
    result["generator_us_per_state"] = cpu["generator_us_per_state"]
    result["generator_rejected"] = generator.rejected
    result["superseded"] = stats.get("superseded")
    result["decode_rejections"] = stats.get("decode_rejections")
    result["service_errors"] = stats.get("errors")
    result["statustexts"] = generator.statustexts
    result["sigterm_exit_s"], result["service_rc"] = stop_s, rc
    result["ok"] = passes(result, config.p99_limit_ms) and rc == 0 and result["started"] == n
    return result


FLOOR_ECHOES: dict[Transport, raw_baselines.Echo] = {"zenoh": "zenoh-fanout", "udp": "udp"}


def measure_floor_n(n: int, config: CapacityConfig) -> dict[str, Any]:
    """The floor at ``n`` vehicles: the same generator (signed frames, a fresh key) against
    the bare echo of ``config.transport`` (:data:`FLOOR_ECHOES`, :mod:`lab.raw_baselines`: on
    zenoh, a subscriber on every vehicle's ``out`` key answering each sample with
    ``session.put`` on its ``in`` key; on UDP, one socket sending every datagram back), which
    returns each state as it came. Latency and CPU figures of the window, as
    :func:`measure_n`'s (``echo_cpu`` for ``service_cpu``)."""
    key = parse_key(generate_key()) if config.sign else None
    port = free_port()
    command = [sys.executable, "-c", raw_baselines.ECHO_CODE, FLOOR_ECHOES[config.transport]]
    with tempfile.TemporaryDirectory(prefix="pdg-floor-") as tmp:
        log = Path(tmp) / "echo.log"
        with helper_process([*command, str(port)], log) as process:
            wait_for_line(process, log, raw_baselines.UP_LINE, START_TIMEOUT_S, "the bare echo")
            with fleet_link(config.transport, port, n) as fleet:
                wait_heard(fleet, START_TIMEOUT_S)
                generator = LoadGenerator(fleet, n, key, echo=True)
                window = _Window(generator, process.pid)
                latencies = generator.run(config.warmup_s, config.window_s, None, window)
    cpu = window.figures()
    result: dict[str, Any] = {
        "n": n,
        "transport": config.transport,
        "echo": FLOOR_ECHOES[config.transport],
        **summarize(latencies, generator.dt_s),
        "echo_cpu": cpu["far_cpu"],
        "generator_cpu": cpu["generator_cpu"],
        "generator_us_per_state": cpu["generator_us_per_state"],
        "generator_rejected": generator.rejected,
    }
    answered = result["states"] * (1.0 - result["unanswered_fraction"])
    rate = answered / config.window_s
    result["echo_us_per_state"] = cpu["far_cpu"] / rate * 1e6 if rate else None
    return result


HEADER = (
    f"{'N':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'unans.':>7} {'failsafe':>8} "
    f"{'svc CPU':>8} {'gen CPU':>8} {'gen us/st':>9}  ok"
)


def _us(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f}"


def format_row(r: dict[str, Any]) -> str:
    """One N's row; a floor row shows the echo's CPU where a service row shows the
    service's, and says ``floor`` for ok."""
    far = r["echo_cpu"] if "echo" in r else r["service_cpu"]
    verdict = "floor" if "echo" in r else ("yes" if r["ok"] else "no")
    return (
        f"{r['n']:>6} {r['p50_ms']:>8.2f} {r['p99_ms']:>8.2f} {r['max_ms']:>8.2f} "
        f"{r['unanswered_fraction']:>7.2%} {r['failsafe_triggers']:>8} "
        f"{far:>8.0%} {r['generator_cpu']:>8.0%} {_us(r['generator_us_per_state']):>9}  {verdict}"
    )


def measure_capacity(config: CapacityConfig, out: TextIO | None = None) -> dict[str, Any]:
    """Search N: the largest passing N (``capacity``, 0 if none), its figures
    (``at_capacity``), every N tried (``tried``) and, unless ``config.floor`` is off, the
    floor at the capacity N (``floor``, :func:`measure_floor_n`). Each row is printed to
    ``out`` as it is measured. CPU figures are fractions of one core over the measured
    window; ``generator_us_per_state`` is the generator's CPU per state sent."""
    if not 1 <= config.start_n <= config.max_n <= MAX_VEHICLES:
        raise ConfigError("capacity", f"need 1 <= start <= max <= {MAX_VEHICLES}")
    if not (config.window_s > 0 and config.warmup_s >= 0):
        raise ConfigError("capacity", "window_s must be > 0 and warmup_s >= 0")
    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(min(old_interval, 2e-4))  # as pdg.cli: hand the GIL over promptly
    tried: list[dict[str, Any]] = []
    try:
        if out is not None:
            print(HEADER, file=out, flush=True)
        ns = search(config.start_n, config.max_n, config.tolerance)
        n = next(ns)
        while True:
            result = measure_n(n, config)
            tried.append(result)
            if out is not None:
                print(format_row(result), file=out, flush=True)
            try:
                n = ns.send(result["ok"])
            except StopIteration:
                break
        best = max((r for r in tried if r["ok"]), key=lambda r: r["n"], default=None)
        floor = None
        if config.floor:  # at the capacity, or where the search started if nothing passed
            floor = measure_floor_n(config.start_n if best is None else best["n"], config)
            if out is not None:
                print(format_row(floor), file=out, flush=True)
    finally:
        sys.setswitchinterval(old_interval)
    return {
        "capacity": best["n"] if best else 0,
        "at_capacity": best,
        "tried": tried,
        "floor": floor,
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(config).items()},
        "cpu_count": os.cpu_count(),
    }


def run(config: CapacityConfig) -> int:
    out = table_stream(config.json_path)
    result = measure_capacity(config, out)
    best = result["at_capacity"]
    if best is None:
        print(
            f"fleet capacity over {config.transport}: no N tried met p99 < "
            f"{config.p99_limit_ms} ms without failsafe",
            file=out,
        )
    else:
        print(
            f"fleet capacity over {config.transport}: N = {best['n']} (p99 "
            f"{best['p99_ms']:.1f} ms; service {best['service_cpu']:.0%} of a core, load "
            f"generator {best['generator_cpu']:.0%})",
            file=out,
        )
    floor = result["floor"]
    if floor is not None:
        print(
            f"floor over {config.transport} at N = {floor['n']} (bare {floor['echo']} echo): "
            f"p99 {floor['p99_ms']:.1f} ms, echo {floor['echo_cpu']:.0%} of a core "
            f"({_us(floor['echo_us_per_state'])} us per state), load generator "
            f"{floor['generator_cpu']:.0%} ({_us(floor['generator_us_per_state'])} us per state)",
            file=out,
        )
    write_json(result, config.json_path)
    return 0 if best is not None else 1
