"""``pdg lab capacity``: the most vehicles one guidance service answers in realtime at 10 Hz.

A light load generator plays N vehicles against one real ``pdg service`` subprocess, over zenoh
(embedded peer mode on loopback, one zenoh session for all N, a publisher per vehicle) or over
UDP (a socket per vehicle, as N autopilots on one host would have): each vehicle does the real
handshake (announcement, ACK of MISSION_START) and then replays a recorded descent of the
default law, one state per control sample, in real signed MAVLink 2 frames made by the real
:class:`~protocol.codec.Codec`. The vehicles' sample phases are spread evenly over the period.
Replaying instead of integrating keeps a vehicle far cheaper than the SITL runtime.

Each state's latency runs from its publication to the arrival of the setpoint that echoes its
stamp. A state whose answer takes longer than one control sample (or never comes) leaves the
vehicle's freshest setpoint older than ``dt`` at the next sample boundary, where
:func:`sim_vehicle.failsafe.select_mode` leaves GUIDED: that is a failsafe trigger.

N passes when p99 latency < ``p99_limit_ms`` and no failsafe triggers; the search doubles N
until it fails (or reaches ``max_n``), then bisects. Every N gets a fresh service process.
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

from lab.scripted_vehicle import mission_start_ack, recorded_descent
from pdg_errors import ConfigError
from protocol.codec import Codec, split_frames
from protocol.errors import DecodeError
from protocol.fleet_link import FleetLink, Transport, fleet_link, vehicle_names, wait_heard
from protocol.keyfile import write_key
from protocol.links import SERVICE_SYSTEM_ID
from protocol.messages import (
    Heartbeat,
    Setpoint,
    StatusText,
)
from protocol.signing import Signing, parse_key
from service.guidance import DEFAULT_LAW
from service.launcher import ServiceProcess, free_port
from sim_vehicle.terminal_output import table_stream, write_json

MAX_SYSTEM_ID = SERVICE_SYSTEM_ID - 1
"""Vehicles use system ids 1..249 (250 is the service)."""
MAX_VEHICLES = MAX_SYSTEM_ID * 255
POLL_S = 0.0005
"""The generator looks for arrived setpoints at least this often [s]."""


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


@dataclass
class _Vehicle:
    index: int
    name: str
    codec: Codec
    started: bool = False
    sample: int = 0
    sent: dict[int, tuple[float, bool]] = field(default_factory=dict)
    """Send time and in-window flag of each state not yet answered, by its ms stamp."""


class LoadGenerator:
    """N replayed vehicles on one :class:`FleetLink`; :meth:`run` plays them in realtime."""

    def __init__(self, fleet: FleetLink, n: int, key: bytes | None):
        descent = recorded_descent()
        self.states, self.announcement = descent.states, descent.announcement
        self.dt_s = self.announcement.dt_s
        self.n = n
        self.statustexts = 0
        self.fleet = fleet
        self._order: list[_Vehicle] = []
        for i, name in enumerate(vehicle_names(n)):
            system_id, component_id = vehicle_ids(i)
            signing = None if key is None else Signing(key, system_id % 256)
            self._order.append(_Vehicle(i, name, Codec(system_id, component_id, signing)))
        self.vehicles = {v.name: v for v in self._order}
        self.latencies: list[float | None] = []

    def _send(self, vehicle: _Vehicle, message: Any, target: int = 0) -> None:
        frames = vehicle.codec.encode(message, target_system=target)
        self.fleet.send(vehicle.index, b"".join(frames))

    def _slot(self, vehicle: _Vehicle, sample_of_slot: int, in_window: bool) -> None:
        """One vehicle's turn: re-announce once a second until started, else send a state."""
        if not vehicle.started:
            if sample_of_slot % 10 == 0:
                self._send(vehicle, Heartbeat(is_guidance=False, active=False))
                self._send(vehicle, self.announcement)
            return
        if vehicle.sample >= len(self.states):
            return  # the recording is flown out
        state = self.states[vehicle.sample]
        if vehicle.sample % 10 == 0:
            self._send(vehicle, Heartbeat(is_guidance=False, active=True))
        vehicle.sample += 1
        frames = b"".join(vehicle.codec.encode(state))
        vehicle.sent[round(state.time_s * 1000)] = (time.monotonic(), in_window)
        self.fleet.send(vehicle.index, frames)

    def _drain(self) -> None:
        """Take in what has arrived; a setpoint's arrival is when it is taken (conservative)."""
        for index, payload in self.fleet.drain():
            arrived = time.monotonic()
            vehicle = self._order[index]
            for frame in split_frames(payload):
                try:
                    msg = vehicle.codec.decode(frame).message
                except DecodeError:
                    continue
                if isinstance(msg, Setpoint):
                    sent = vehicle.sent.pop(round(msg.time_s * 1000), None)
                    if sent is not None and sent[1]:
                        self.latencies.append(arrived - sent[0])
                elif (ack := mission_start_ack(msg)) is not None:
                    vehicle.started = True
                    self._send(vehicle, ack, SERVICE_SYSTEM_ID)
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
        while stop is None or not stop.is_set():
            now = time.monotonic()
            if now >= end + self.dt_s:
                break
            due = t0 + slot_time(slot, self.n, self.dt_s)
            while due <= now and due < end:
                if not window_open and due >= begin:
                    window_open = True
                    if on_window is not None:
                        on_window(True)
                self._slot(self._order[slot % self.n], slot // self.n, window_open)
                slot += 1
                due = t0 + slot_time(slot, self.n, self.dt_s)
            self._drain()
            wake = min(due, end + self.dt_s, time.monotonic() + POLL_S)
            time.sleep(max(wake - time.monotonic(), 0.0))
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
        fleet = stack.enter_context(fleet_link(transport, service.port, n))
        generator = LoadGenerator(fleet, n, key)
        stack.callback(service.stop)  # stopped before its peers go
        wait_heard(fleet, 20.0)
        yield service, generator


def measure_n(n: int, config: CapacityConfig) -> dict[str, Any]:
    """One service process loaded with ``n`` vehicles: latency and CPU figures of the window."""
    marks: dict[str, tuple[float, float, float]] = {}
    with (
        tempfile.TemporaryDirectory(prefix="pdg-capacity-") as tmp,
        loaded_service(n, Path(tmp), config.sign, config.law, config.transport) as (
            service,
            generator,
        ),
    ):

        def on_window(start: bool) -> None:
            marks["start" if start else "end"] = (
                time.monotonic(),
                process_cpu_s(service.process.pid),
                time.process_time(),
            )

        latencies = generator.run(config.warmup_s, config.window_s, None, on_window)
        rc, stop_s = service.stop()
        stats = service.stats()
    (w0, s0, g0), (w1, s1, g1) = marks["start"], marks["end"]
    result: dict[str, Any] = {
        "n": n,
        "transport": config.transport,
        **summarize(latencies, generator.dt_s),
    }
    result["started"] = sum(v.started for v in generator.vehicles.values())
    result["service_cpu"] = (s1 - s0) / (w1 - w0)
    result["generator_cpu"] = (g1 - g0) / (w1 - w0)
    result["superseded"] = stats.get("superseded")
    result["decode_rejections"] = stats.get("decode_rejections")
    result["service_errors"] = stats.get("errors")
    result["statustexts"] = generator.statustexts
    result["sigterm_exit_s"], result["service_rc"] = stop_s, rc
    result["ok"] = passes(result, config.p99_limit_ms) and rc == 0 and result["started"] == n
    return result


HEADER = (
    f"{'N':>6} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} {'unans.':>7} {'failsafe':>8} "
    f"{'svc CPU':>8} {'gen CPU':>8}  ok"
)


def format_row(r: dict[str, Any]) -> str:
    return (
        f"{r['n']:>6} {r['p50_ms']:>8.2f} {r['p99_ms']:>8.2f} {r['max_ms']:>8.2f} "
        f"{r['unanswered_fraction']:>7.2%} {r['failsafe_triggers']:>8} "
        f"{r['service_cpu']:>8.0%} {r['generator_cpu']:>8.0%}  {'yes' if r['ok'] else 'no'}"
    )


def measure_capacity(config: CapacityConfig, out: TextIO | None = None) -> dict[str, Any]:
    """Search N: the largest passing N (``capacity``, 0 if none), its figures
    (``at_capacity``) and every N tried (``tried``). Each row is printed to ``out`` as it is
    measured. CPU figures are fractions of one core over the measured window."""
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
    finally:
        sys.setswitchinterval(old_interval)
    best = max((r for r in tried if r["ok"]), key=lambda r: r["n"], default=None)
    return {
        "capacity": best["n"] if best else 0,
        "at_capacity": best,
        "tried": tried,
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
    write_json(result, config.json_path)
    return 0 if best is not None else 1
