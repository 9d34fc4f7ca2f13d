"""Third-party baselines: echoes written on zenoh-python's public API and on plain sockets alone.

Nothing here goes through the project's transports, codec or service, so the figures they give
are what zenoh and the kernel cost, not what our code costs:

* a callback echo: a zenoh subscriber whose callback answers each sample with ``session.put``
  (peer mode on loopback, multicast scouting off), and its UDP counterpart, a socket that sends
  every datagram straight back;
* their pingers: sequential round trips of one payload, timed on the caller's clock;
* a fan-out echo for fleets: subscribed to every vehicle's ``out`` key, it answers each sample
  on the same vehicle's ``in`` key with ``session.put`` (the floor under a service on zenoh).

Each echo runs in its own process (``python -c``, see :data:`ECHO_CODE`) until SIGTERM and
prints :data:`UP_LINE` once it listens.
"""

from __future__ import annotations

import contextlib
import select
import signal
import socket
import threading
import time
from collections.abc import Generator
from types import FrameType
from typing import Literal

import zenoh

Echo = Literal["zenoh", "udp", "zenoh-fanout"]
UP_LINE = "raw echo up"
ECHO_CODE = "import sys, lab.raw_baselines as r; r.echo_main(sys.argv[1], int(sys.argv[2]))"
"""``python -c`` code of an echo process; its arguments: which echo, the loopback port."""
PING_KEY, PONG_KEY = "raw/ping", "raw/pong"
FANOUT_IN, FANOUT_OUT = "pdg/*/mavlink/out", "/mavlink/in"
"""The fan-out echo hears every vehicle's ``out`` key and answers on its ``in`` key."""
Trips = Generator[float, None, None]


def _config(listen: int | None = None, connect: int | None = None) -> zenoh.Config:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    if listen is not None:
        config.insert_json5("listen/endpoints", f'["tcp/127.0.0.1:{listen}"]')
    if connect is not None:
        config.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{connect}"]')
    return config


def _until_sigterm() -> threading.Event:
    stop = threading.Event()

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    return stop


def echo_main(kind: Echo, port: int) -> None:
    """Run one echo on loopback ``port`` until SIGTERM."""
    stop = _until_sigterm()
    if kind == "udp":
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind(("127.0.0.1", port))
            print(UP_LINE, flush=True)
            while not stop.is_set():
                if select.select([sock], [], [], 0.05)[0]:
                    payload, address = sock.recvfrom(65536)
                    sock.sendto(payload, address)
        return
    session = zenoh.open(_config(listen=port))
    try:
        if kind == "zenoh":
            subscriber = session.declare_subscriber(
                PING_KEY, lambda sample: session.put(PONG_KEY, sample.payload)
            )
        else:

            def answer(sample: zenoh.Sample) -> None:
                key = str(sample.key_expr)
                session.put(key[: key.rindex("/mavlink/")] + FANOUT_OUT, sample.payload)

            subscriber = session.declare_subscriber(FANOUT_IN, answer)
        print(UP_LINE, flush=True)
        stop.wait()
        subscriber.undeclare()
    finally:
        session.close()


def zenoh_trips(port: int, payload: bytes, timeout_s: float = 2.0) -> Trips:
    """Round trips of ``payload`` through the zenoh callback echo on ``port``, one per
    ``next``: ``session.put`` on the ping key, a callback on the pong key that sets an event,
    the caller waiting on it. Closing the generator closes the session."""
    session = zenoh.open(_config(connect=port))
    arrived = threading.Event()
    try:
        subscriber = session.declare_subscriber(PONG_KEY, lambda sample: arrived.set())
        deadline = time.monotonic() + 30.0
        while True:  # until the echo's subscription has reached this session
            arrived.clear()
            session.put(PING_KEY, payload)
            if arrived.wait(0.2):
                break
            if time.monotonic() > deadline:
                raise TimeoutError("the zenoh echo does not answer")
        while True:
            arrived.clear()
            start = time.perf_counter()
            session.put(PING_KEY, payload)
            if not arrived.wait(timeout_s):
                raise TimeoutError(f"no echo within {timeout_s} s")
            yield time.perf_counter() - start
    finally:
        with contextlib.suppress(Exception):
            subscriber.undeclare()
        session.close()


def udp_trips(port: int, payload: bytes, timeout_s: float = 2.0) -> Trips:
    """Round trips of ``payload`` through the UDP echo on ``port``, one per ``next``."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.connect(("127.0.0.1", port))
        sock.settimeout(timeout_s)
        while True:
            start = time.perf_counter()
            sock.send(payload)
            sock.recv(65536)
            yield time.perf_counter() - start
