"""``pdg lab fuzz``: hostile input against the service's and the vehicle's MAVLink front ends.

Each target is the real thing behind an in-memory transport: the guidance server guiding one
announced vehicle, and a vehicle runtime in mid-descent taking setpoints. Between legitimate
messages (fresh states; fresh setpoints) the fuzzer sends, as raw transport payloads, seeded
draws of: random bytes, bit flips of valid frames, truncated frames, wrong CRCs, valid frames
with a NaN, infinite or huge field (CRC fixed up), frames from the wrong system or for another
target, time going backwards, replays, unknown vehicles and floods. It counts inputs per kind,
rejections per reason and exceptions (crashes), and checks with its own bookkeeping that no
setpoint was computed from, or applied for, anything but a legitimate message.
"""

from __future__ import annotations

import contextlib
import logging
import struct
import sys
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from lab.scripted_vehicle import mission_start_ack, recorded_descent
from protocol.codec import CRC_LEN, HEADER_LEN, Codec
from protocol.dialect.generated import pdg as mav
from protocol.errors import TransportTimeout
from protocol.link import MavlinkLink
from protocol.links import SERVICE_COMPONENT_ID, SERVICE_SYSTEM_ID, VEHICLE_COMPONENT_ID
from protocol.messages import (
    Command,
    CommandRequest,
    Setpoint,
    VehicleState,
)
from protocol.transport import MemoryBus, MemoryTransport
from service.config import ServiceConfig
from service.guidance import DEFAULT_LAW
from service.server import GuidanceServer
from sim_vehicle.closed_loop import ic_rng
from sim_vehicle.runtime import VehicleConfig, VehicleRuntime
from sim_vehicle.scenario import load_scenario
from sim_vehicle.terminal_output import write_json

KINDS = (
    "random_bytes",
    "bit_flips",
    "truncated",
    "bad_crc",
    "poisoned_field",
    "wrong_system",
    "time_backwards",
    "replay",
    "unknown_vehicle",
    "flood",
)
POISON = (float("nan"), float("inf"), float("-inf"), 3.0e38, -3.0e38)
IGNORED_FIELDS = {
    "SET_POSITION_TARGET_LOCAL_NED": {"x", "y", "z", "vx", "vy", "vz", "yaw", "yaw_rate"}
}
"""Fields the type mask tells the receiver to ignore: anything there, NaN included, is valid."""


def float_offsets(frame: bytes) -> list[int]:
    """Payload offsets of the float fields of ``frame``'s message that the receiver uses."""
    message = mav.mavlink_map[frame[7] | (frame[8] << 8) | (frame[9] << 16)]
    ignored = IGNORED_FIELDS.get(message.msgname, set())
    codes = message.unpacker.format.lstrip("<")  # one struct code per field, wire order
    offsets, at = [], 0
    for name, code in zip(message.ordered_fieldnames, codes, strict=True):
        if code == "f" and name not in ignored:
            offsets.append(at)
        at += struct.calcsize("<" + code)
    return offsets


LEGIT_EVERY = 10
"""One legitimate message per this many hostile ones."""


@dataclass(frozen=True)
class FuzzConfig:
    count: int = 100_000
    seed: int = 0
    json_path: str | None = None


def fix_crc(frame: bytearray) -> None:
    """Recompute a MAVLink 2 frame's CRC after its payload was edited."""
    n = frame[1]
    extra = mav.mavlink_map[frame[7] | (frame[8] << 8) | (frame[9] << 16)].crc_extra
    crc = mav.x25crc(bytes(frame[1 : HEADER_LEN + n]))
    crc.accumulate(bytes((extra,)))
    struct.pack_into("<H", frame, HEADER_LEN + n, crc.crc)


class Mutator:
    """Seeded hostile variants of valid frames."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def random_bytes(self) -> bytes:
        n = int(self.rng.integers(0, 300))
        head = b"\xfd" if self.rng.random() < 0.5 else b""  # half look like a v2 frame
        return head + self.rng.bytes(n)

    def bit_flips(self, frame: bytes) -> bytes:
        out = bytearray(frame)
        for _ in range(int(self.rng.integers(1, 4))):
            bit = int(self.rng.integers(0, 8 * len(out)))
            out[bit // 8] ^= 1 << (bit % 8)
        return bytes(out)

    def truncated(self, frame: bytes) -> bytes:
        return frame[: int(self.rng.integers(0, len(frame)))]

    def bad_crc(self, frame: bytes) -> bytes:
        out = bytearray(frame)
        at = HEADER_LEN + out[1] + int(self.rng.integers(0, CRC_LEN))
        out[at] ^= int(self.rng.integers(1, 256))
        return bytes(out)

    FRAME_KINDS = ("random_bytes", "bit_flips", "truncated", "bad_crc", "replay", "flood")
    """The kinds made from a valid frame alone, the same for every target."""

    def frame_kind(self, kind: str, valid: bytes) -> list[bytes]:
        """The payloads of one input of a ``FRAME_KINDS`` kind, made from ``valid``."""
        if kind == "random_bytes":
            return [self.random_bytes()]
        if kind == "bit_flips":
            return [self.bit_flips(valid)]
        if kind == "truncated":
            return [self.truncated(valid)]
        if kind == "bad_crc":
            return [self.bad_crc(valid)]
        if kind == "replay":
            return [valid]
        # flood: a burst of replays and garbage
        return [
            valid if self.rng.random() < 0.5 else self.random_bytes()
            for _ in range(int(self.rng.integers(50, 200)))
        ]

    def poisoned_field(self, frame: bytes) -> bytes:
        """A float32 field the receiver uses set to NaN, +-Inf or +-3e38, CRC made valid."""
        out = bytearray(frame)
        offsets = float_offsets(frame)
        at = HEADER_LEN + offsets[int(self.rng.integers(0, len(offsets)))]
        struct.pack_into("<f", out, at, POISON[int(self.rng.integers(0, len(POISON)))])
        fix_crc(out)
        return bytes(out)


@dataclass
class Tally:
    """What one target saw: inputs per kind, rejections per reason, crashes, wrong outputs."""

    inputs: Counter[str]
    rejections: Counter[str]
    crashes: int = 0
    legitimate: int = 0
    outputs_from_rejected: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "inputs": sum(self.inputs.values()),
            "inputs_by_kind": dict(sorted(self.inputs.items())),
            "legitimate": self.legitimate,
            "rejections_by_reason": dict(sorted(self.rejections.items())),
            "crashes": self.crashes,
            "outputs_from_rejected": self.outputs_from_rejected,
        }


def _drain(link: MavlinkLink) -> list[Any]:
    out = []
    while True:
        try:
            out.append(link.recv(0.0).message)
        except TransportTimeout:
            return out


def fuzz_service(count: int, rng: np.random.Generator) -> Tally:
    """The guidance server, one announced vehicle, ``count`` hostile payloads."""
    bus = MemoryBus()
    server = GuidanceServer(
        ServiceConfig(default_law=DEFAULT_LAW),
        MavlinkLink(bus.endpoint(bus.SERVICE), Codec(SERVICE_SYSTEM_ID, SERVICE_COMPONENT_ID)),
    )
    tally = Tally(Counter(), Counter())

    def pump() -> None:
        while True:
            try:
                rx = server.link.recv(0.0)
            except TransportTimeout:
                return
            try:
                server.handle(rx)
            except Exception:
                tally.crashes += 1

    vehicle_ep = bus.endpoint("lander-1")
    vehicle = MavlinkLink(vehicle_ep, Codec(1, VEHICLE_COMPONENT_ID))
    vehicle.send(recorded_descent().announcement)
    pump()
    acks = [a for a in map(mission_start_ack, _drain(vehicle)) if a is not None]
    if not acks:
        raise RuntimeError("the service did not start the fuzzed vehicle's mission")
    vehicle.send(acks[0])
    pump()
    _drain(vehicle)
    impostor = Codec(99, VEHICLE_COMPONENT_ID)
    mutate = Mutator(rng)
    legit_stamps: set[float] = set()
    answered: set[float] = set()
    sent: list[bytes] = []
    t_ms = 0

    def state(time_ms: int) -> VehicleState:
        t = time_ms / 1000.0
        return VehicleState(
            t, np.array([100.0 - 2.0 * t, 1500.0 - 25.0 * t]), np.array([-2.0, -25.0]),
            50_000.0, 10_000.0,
        )  # fmt: skip

    def frames_of(codec: Codec, time_ms: int) -> list[bytes]:
        return codec.encode(state(time_ms))

    for i in range(count):
        if i % LEGIT_EVERY == 0 and t_ms < 49_000:
            t_ms += 5
            frames = frames_of(vehicle.codec, t_ms)
            vehicle_ep.send(b"".join(frames))
            sent.extend(frames)
            legit_stamps.add(t_ms / 1000.0)
            tally.legitimate += 1
        kind = KINDS[int(rng.integers(0, len(KINDS)))]
        tally.inputs[kind] += 1
        valid = sent[int(rng.integers(0, len(sent)))] if sent else frames_of(vehicle.codec, 1)[0]
        source: MemoryTransport = vehicle_ep
        if kind in Mutator.FRAME_KINDS:
            payloads = mutate.frame_kind(kind, valid)
        elif kind == "poisoned_field":
            payloads = [
                b"".join(mutate.poisoned_field(f) for f in frames_of(vehicle.codec, t_ms + 1))
            ]
        elif kind == "wrong_system":
            payloads = [b"".join(frames_of(impostor, t_ms + 1))]
        elif kind == "time_backwards":
            payloads = [b"".join(frames_of(vehicle.codec, int(rng.integers(0, max(t_ms, 1)))))]
        else:  # unknown_vehicle
            source = bus.endpoint(f"intruder-{int(rng.integers(0, 50))}")
            payloads = [b"".join(frames_of(Codec(77, 1), t_ms + 1))]
        for payload in payloads:
            source.send(payload)
        pump()
        for msg in _drain(vehicle):
            if isinstance(msg, Setpoint):
                if msg.time_s in legit_stamps:
                    answered.add(msg.time_s)
                else:
                    tally.outputs_from_rejected += 1
    missed = len(legit_stamps - answered)
    if missed:
        tally.rejections["false_rejection"] += missed
    for peer in server.peers.values():
        tally.rejections.update(peer.rejections)
        if peer.name != "lander-1" and peer.session is not None:
            tally.outputs_from_rejected += 1  # an intruder must never get a session
    tally.rejections.update({f"decode:{k}": v for k, v in server.link.rejections.items()})
    return tally


def fuzz_vehicle(count: int, rng: np.random.Generator) -> Tally:
    """A vehicle runtime 25 s into its descent, guided by us, ``count`` hostile payloads."""
    scenario = load_scenario()
    bus = MemoryBus()
    service_ep = bus.endpoint(bus.SERVICE)
    guidance = Codec(SERVICE_SYSTEM_ID, SERVICE_COMPONENT_ID)
    runtime = VehicleRuntime(
        VehicleConfig(name="lander-1", system_id=1),
        scenario,
        scenario.case(1).initial_states[0],
        MavlinkLink(bus.endpoint("lander-1"), Codec(1, VEHICLE_COMPONENT_ID)),
        ic_rng(0, 1, 0),
    )
    for _ in range(250):
        runtime.lander.step(np.array([0.0, 300_000.0]))
    tally = Tally(Counter(), Counter())
    mutate = Mutator(rng)

    def send(codec: Codec, message: Any, target: int = 1) -> list[bytes]:
        return codec.encode(message, target_system=target, target_component=1)

    start = send(guidance, CommandRequest(Command.MISSION_START, 1))
    service_ep.send(start[0], "lander-1")

    def take() -> None:
        while True:
            try:
                rx = runtime.link.recv(0.0)
            except TransportTimeout:
                return
            except Exception:
                tally.crashes += 1
                continue
            try:
                runtime.handle_message(rx)
            except Exception:
                tally.crashes += 1

    take()
    impostor = Codec(99, SERVICE_COMPONENT_ID)
    sent: list[bytes] = []
    t_ms = 15_000  # legitimate stamps run from 15 s up to the vehicle's 25 s
    force = np.array([1.0e5, 3.0e5])

    for i in range(count):
        if i % LEGIT_EVERY == 0 and t_ms < 25_000:
            t_ms += 1
            sp = Setpoint(t_ms / 1000.0, force)
            frames = send(guidance, sp)
            service_ep.send(frames[0], "lander-1")
            sent.extend(frames)
            take()
            tally.legitimate += 1
            latest = runtime.latest_setpoint
            if latest is None or latest.time_s != sp.time_s:
                tally.rejections["false_rejection"] += 1
        kind = KINDS[int(rng.integers(0, len(KINDS)))]
        tally.inputs[kind] += 1
        valid = sent[int(rng.integers(0, len(sent)))] if sent else start[0]
        fresh = Setpoint(25.0, force)
        payloads: list[bytes]
        if kind in Mutator.FRAME_KINDS:
            payloads = mutate.frame_kind(kind, valid)
        elif kind == "poisoned_field":
            payloads = [mutate.poisoned_field(send(guidance, fresh)[0])]
        elif kind == "wrong_system":  # from another system, or for another vehicle
            if rng.random() < 0.5:
                payloads = send(impostor, fresh)
            else:
                payloads = send(guidance, fresh, target=2)
        elif kind == "time_backwards":
            payloads = send(guidance, Setpoint(int(rng.integers(0, t_ms)) / 1000.0, force))
        elif rng.random() < 0.5:  # unknown_vehicle: a setpoint from the future ...
            payloads = send(guidance, Setpoint(25.0 + float(rng.uniform(0.001, 100)), force))
        else:  # ... or an absurd one
            payloads = send(guidance, Setpoint(25.0, force * float(rng.uniform(11, 1e6))))
        before = runtime.latest_setpoint
        for payload in payloads:
            service_ep.send(payload, "lander-1")
        take()
        if runtime.latest_setpoint is not before:  # hostile input must never become the command
            tally.outputs_from_rejected += 1
    tally.rejections.update(runtime.counters.events)
    tally.rejections.update({f"decode:{k}": v for k, v in runtime.link.rejections.items()})
    return tally


@contextlib.contextmanager
def _rejections_unlogged() -> Iterator[None]:
    """The service's and the vehicle's rejection warnings held back while they are fuzzed in
    this process (every input is hostile on purpose; the tallies count them), unless logging
    is verbose (``pdg -v``)."""
    loggers = [logging.getLogger(name) for name in ("service.server", "sim_vehicle.runtime")]
    if logging.getLogger().isEnabledFor(logging.DEBUG):
        yield
        return
    levels = [logger.level for logger in loggers]
    for logger in loggers:
        logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        for logger, level in zip(loggers, levels, strict=True):
            logger.setLevel(level)


def run(config: FuzzConfig) -> int:
    targets: dict[str, Callable[[int, np.random.Generator], Tally]] = {
        "service": fuzz_service,
        "vehicle": fuzz_vehicle,
    }
    report: dict[str, Any] = {"seed": config.seed, "count_per_decoder": config.count}
    for k, (name, target) in enumerate(targets.items()):
        with _rejections_unlogged():
            tally = target(config.count, np.random.default_rng([config.seed, k]))
        report[name] = tally.as_dict()
        print(
            f"{name}: {sum(tally.inputs.values())} hostile inputs, {tally.legitimate} "
            f"legitimate, {tally.crashes} crashes, {tally.outputs_from_rejected} outputs from "
            "rejected input",
            file=sys.stderr,
        )
    write_json(report, config.json_path)
    clean = all(
        report[n]["crashes"] == 0 and report[n]["outputs_from_rejected"] == 0 for n in targets
    )
    return 0 if clean else 1
