"""Garbage at a UDP port, from a process of its own: what ``pdg lab flood`` sends.

A seeded pool of payloads in four kinds, a quarter each: random bytes (nearly all fail at the
first byte), random bytes after the MAVLink 2 magic (0xFD), and whole, well-formed states (the
two frames of a real state, CRCs right) from random system ids that are unsigned or signed with
a key that is not the service's (``bad_signature``: the decoder's dearest path, CRC and SHA-256
both). A sender makes its pool, prints :data:`UP_LINE` and waits for :data:`GO_SIGNAL` (so
that its start-up is not part of the flood); then it cycles through the pool in batches of
:data:`BATCH`, each from the next of ``sources`` sockets of its own (a source port each), at a
target rate (in slots of :data:`SLOT_S`) or as fast as it can, until SIGTERM; then it prints
one line, :data:`REPORT_PREFIX` and a JSON object: datagrams sent, the seconds from the first
to the last, and the sends that failed. A sender whose parent is gone stops too. A batch goes
out in one ``sendmmsg`` call where libc has it (Linux): about a third of the CPU per datagram
of one ``send`` each, so the flood takes less of the machine from the landers, which it is
meant to reach only through the service.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import random
import signal
import socket
import time
from collections.abc import Callable
from types import FrameType
from typing import Any

import numpy as np

from protocol.codec import Codec
from protocol.messages import VehicleState
from protocol.signing import Signing, generate_key, parse_key

SENDER_CODE = "import sys, lab.flood_sender as s; s.sender_main(sys.argv[1])"
"""``python -c`` code of a sender process; its argument: :func:`sender_main`'s JSON."""
REPORT_PREFIX = "flood sender report "
UP_LINE = "flood sender up"
GO_SIGNAL = signal.SIGUSR1
"""What starts a sender that is up."""
SLOT_S = 0.005
POOL_SIZE = 4096
BATCH = 256
"""Datagrams of one send call (and between two looks at the clock and the stop flag)."""


def garbage_pool(seed: int, size: int = POOL_SIZE) -> list[bytes]:
    """``size`` payloads, the four kinds of the module docstring in turn."""
    rng = random.Random(seed)
    foreign = Signing(parse_key(generate_key()), 1)
    out: list[bytes] = []
    for i in range(size):
        kind = i % 4
        if kind == 0:
            out.append(rng.randbytes(rng.randint(1, 280)))
        elif kind == 1:
            out.append(b"\xfd" + rng.randbytes(rng.randint(8, 280)))
        else:
            codec = Codec(rng.randint(1, 249), 1, foreign if kind == 3 else None)
            state = VehicleState(
                time_s=rng.uniform(0.0, 50.0),
                r_m=np.array([rng.uniform(-2000.0, 2000.0), rng.uniform(0.0, 1500.0)]),
                v_m_s=np.array([rng.uniform(-100.0, 100.0), rng.uniform(-80.0, 0.0)]),
                mass_kg=rng.uniform(1500.0, 1905.0),
                propellant_kg=rng.uniform(0.0, 400.0),
            )
            out.append(b"".join(codec.encode(state)))
    return out


class _IoVec(ctypes.Structure):
    _fields_ = [("base", ctypes.c_void_p), ("length", ctypes.c_size_t)]


class _MsgHdr(ctypes.Structure):
    _fields_ = [
        ("name", ctypes.c_void_p),
        ("namelen", ctypes.c_uint32),
        ("iov", ctypes.POINTER(_IoVec)),
        ("iovlen", ctypes.c_size_t),
        ("control", ctypes.c_void_p),
        ("controllen", ctypes.c_size_t),
        ("flags", ctypes.c_int),
    ]


class _MMsgHdr(ctypes.Structure):
    _fields_ = [("header", _MsgHdr), ("length", ctypes.c_uint)]


def _libc_sendmmsg() -> Callable[..., int] | None:
    """libc's ``sendmmsg``, or None where there is none."""
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    return getattr(ctypes.CDLL(name, use_errno=True), "sendmmsg", None)


class Batch:
    """Payloads sent together on a connected socket: one ``sendmmsg`` (its message vector is
    built once, here) or, without it, one ``send`` each. ``send`` returns how many went out."""

    def __init__(self, payloads: list[bytes], sendmmsg: Callable[..., int] | None) -> None:
        self.payloads, self._sendmmsg = payloads, sendmmsg
        n = len(payloads)
        self._buffers = [ctypes.create_string_buffer(p, len(p)) for p in payloads]
        self._iov = (_IoVec * n)()
        self._messages = (_MMsgHdr * n)()
        for k, (buffer, payload) in enumerate(zip(self._buffers, payloads, strict=True)):
            self._iov[k].base = ctypes.cast(buffer, ctypes.c_void_p)
            self._iov[k].length = len(payload)
            self._messages[k].header.iov = ctypes.pointer(self._iov[k])
            self._messages[k].header.iovlen = 1

    def send(self, sock: socket.socket, n: int) -> int:
        """The first ``n`` payloads on ``sock``; how many the kernel took."""
        if self._sendmmsg is not None:
            return max(self._sendmmsg(sock.fileno(), self._messages, n, 0), 0)
        sent = 0
        for payload in self.payloads[:n]:
            try:
                sock.send(payload)
            except OSError:  # an ICMP error from an earlier send (the port closed)
                continue
            sent += 1
        return sent


def sender_main(arguments: str) -> None:
    """One sender: ``arguments`` is JSON with ``port`` (loopback), ``rate`` (datagrams/s, or
    null: as fast as it can), ``sources`` and ``seed``."""
    args: dict[str, Any] = json.loads(arguments)
    stopping = False

    def stop(signum: int, frame: FrameType | None) -> None:
        nonlocal stopping
        stopping = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    pool, sendmmsg = garbage_pool(int(args["seed"])), _libc_sendmmsg()
    batches = [Batch(pool[k : k + BATCH], sendmmsg) for k in range(0, len(pool), BATCH)]
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(int(args["sources"]))]
    for sock in socks:
        sock.connect(("127.0.0.1", int(args["port"])))
    rate = args["rate"]
    per_slot = None if rate is None else float(rate) * SLOT_S
    calls = tried = sent = 0
    owed = 0.0
    parent = os.getppid()
    signal.pthread_sigmask(signal.SIG_BLOCK, {GO_SIGNAL})
    print(UP_LINE, flush=True)
    while not stopping and os.getppid() == parent:
        if signal.sigtimedwait({GO_SIGNAL}, 0.1) is not None:
            break
    first = time.monotonic()
    next_slot = first
    while not stopping and os.getppid() == parent:
        due = BATCH
        if per_slot is not None:
            owed += per_slot
            due = int(owed)
            owed -= due
        while due > 0:
            n = min(due, BATCH)
            sent += batches[calls % len(batches)].send(socks[calls % len(socks)], n)
            tried, due, calls = tried + n, due - n, calls + 1
        if per_slot is not None:
            next_slot += SLOT_S
            pause = next_slot - time.monotonic()
            if pause > 0.0:
                time.sleep(pause)
            elif pause < -0.1:  # fallen far behind: owe nothing for the lost time
                next_slot = time.monotonic()
    last = time.monotonic()
    for sock in socks:
        sock.close()
    report = {"sent": sent, "seconds": last - first, "failed": tried - sent}
    print(REPORT_PREFIX + json.dumps(report), flush=True)
