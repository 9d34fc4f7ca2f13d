"""``pdg lab floor``: what the transport alone costs a service, at N vehicles at 10 Hz.

A service that decodes nothing and runs no law still takes one sample in and sends one out per
state. This holds the service's own endpoint
(:class:`~protocol.zenoh_transport.ZenohServiceTransport`, which answers with ``session.put``, or
:class:`~protocol.udp_transport.UdpServiceTransport`) in a subprocess that only sends every
payload straight back to its sender, and plays the load generator's
:class:`~lab.capacity.FleetLink` of N vehicles against it, each sending a state-sized payload at
10 Hz with phases spread over the period and only counting what comes back. The echo's CPU
per state answered is the floor under any service on that transport; the fraction answered
says whether the echo (or, on a small machine, the generator beside it) kept up.
"""

from __future__ import annotations

import contextlib
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from lab.capacity import POLL_S, process_cpu_s, slot_time
from lab.scripted_vehicle import recorded_descent
from protocol.codec import Codec
from protocol.errors import TransportTimeout
from protocol.fleet_link import FleetLink, Transport, fleet_link, wait_heard
from protocol.links import LinkOptions, service_transport
from protocol.signing import Signing, generate_key, parse_key
from service.launcher import free_port, helper_process, wait_for_line
from sim_vehicle.terminal_output import table_stream, write_json

RATE_HZ = 10.0
START_TIMEOUT_S = 20.0
UP_LINE = "transport echo up"
ECHO_CODE = "import sys, lab.transport_floor as f; f.echo_main(sys.argv[1], int(sys.argv[2]))"
"""``python -c`` code of the echo process; its arguments: transport, port."""


@dataclass(frozen=True)
class FloorConfig:
    ns: tuple[int, ...] = (250, 500, 1000)
    window_s: float = 8.0
    warmup_s: float = 2.0


def echo_main(transport: Transport, port: int) -> None:
    """The echo process: every payload heard on the service endpoint (the embedded zenoh
    listener, or UDP, on loopback ``port``) goes straight back to its sender, until SIGTERM."""
    from service.app import stop_on_signals

    sys.setswitchinterval(2e-4)  # as ``pdg.cli.main`` sets it for the service
    stop = threading.Event()
    stop_on_signals(stop)
    # unsigned: an echo decodes nothing, and its listener then admits the generator unasked
    options = LinkOptions(
        transport=transport, port=port, udp_service=("127.0.0.1", port), no_signing=True
    )
    with service_transport(options) as endpoint:
        print(UP_LINE, flush=True)
        while not stop.is_set():
            with contextlib.suppress(TransportTimeout):
                datagram = endpoint.recv(0.05)
                endpoint.send(datagram.payload, datagram.peer)


def measure_echo(
    transport: Transport, n: int, config: FloorConfig, workdir: Path
) -> dict[str, Any]:
    """``n`` vehicles against a fresh echo: its CPU (fraction of a core) and the generator's
    over the window, the fraction of the window's states answered, and the echo's CPU per state
    answered [us]."""
    port = free_port()
    command = [sys.executable, "-c", ECHO_CODE, transport, str(port)]
    log = workdir / f"echo-{transport}-{n}.log"
    with helper_process(command, log) as process:
        wait_for_line(process, log, UP_LINE, START_TIMEOUT_S, "the transport echo")
        with fleet_link(transport, port, n) as fleet:
            wait_heard(fleet, START_TIMEOUT_S)
            played = _play(fleet, n, config, process.pid)
    answered = played["got"] / played["sent"] if played["sent"] else 0.0
    rate = played["got"] / played["wall_s"]
    return {
        "transport": transport,
        "n": n,
        "echo_cpu": played["cpu"],
        "generator_cpu": played["generator_cpu"],
        "answered_fraction": answered,
        "us_per_state": played["cpu"] / rate * 1e6 if rate else None,
    }


def _state_payload() -> bytes:
    """A state's two frames as a vehicle sends them (signed, with a throwaway key)."""
    codec = Codec(1, 1, Signing(parse_key(generate_key()), 1))
    states = recorded_descent().states
    return b"".join(codec.encode(states[len(states) // 2]))


def _play(fleet: FleetLink, n: int, config: FloorConfig, pid: int) -> dict[str, float]:
    """Play the states for warm-up plus window: over the window, the echo's and the
    generator's CPU, the states sent and the answers taken."""
    dt, payload = 1.0 / RATE_HZ, _state_payload()
    t0 = time.monotonic()
    begin, end = t0 + config.warmup_s, t0 + config.warmup_s + config.window_s
    slot = sent = got = 0
    marks: dict[str, tuple[float, float, float]] = {}
    while True:
        now = time.monotonic()
        if "begin" not in marks and now >= begin:
            marks["begin"] = (now, process_cpu_s(pid), time.process_time())
        if now >= end:
            marks["end"] = (now, process_cpu_s(pid), time.process_time())
            break
        due = t0 + slot_time(slot, n, dt)
        while due <= now:
            fleet.send(slot % n, payload)
            sent += "begin" in marks
            slot += 1
            due = t0 + slot_time(slot, n, dt)
        arrived = fleet.discard()
        got += arrived if "begin" in marks else 0
        time.sleep(max(min(due, now + POLL_S) - time.monotonic(), 0.0))
    (w0, c0, g0), (w1, c1, g1) = marks["begin"], marks["end"]
    wall = w1 - w0
    return {
        "cpu": (c1 - c0) / wall,
        "generator_cpu": (g1 - g0) / wall,
        "wall_s": wall,
        "sent": sent,
        "got": got,
    }


FLOOR_HEADER = f"{'N':>6} {'answered':>9} {'echo CPU':>9} {'gen CPU':>8} {'us/state':>9}"


def format_floor_row(r: dict[str, Any]) -> str:
    us = "-" if r["us_per_state"] is None else f"{r['us_per_state']:.0f}"
    return (
        f"{r['n']:>6} {r['answered_fraction']:>9.1%} {r['echo_cpu']:>9.0%} "
        f"{r['generator_cpu']:>8.0%} {us:>9}"
    )


def measure_floor(
    transport: Transport, config: FloorConfig, out: TextIO | None = None
) -> list[dict[str, Any]]:
    """:func:`measure_echo` at each of ``config.ns``, each row printed to ``out`` as measured."""
    if out is not None:
        print(f"transport floor over {transport}: an echo on the service endpoint", file=out)
        print(FLOOR_HEADER, file=out, flush=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="pdg-floor-") as tmp:
        for n in config.ns:
            rows.append(measure_echo(transport, n, config, Path(tmp)))
            if out is not None:
                print(format_floor_row(rows[-1]), file=out, flush=True)
    return rows


def run(transport: Transport, config: FloorConfig, json_path: str | None) -> int:
    rows = measure_floor(transport, config, table_stream(json_path))
    write_json({"transport": transport, "floor": rows}, json_path)
    return 0
