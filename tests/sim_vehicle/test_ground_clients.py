"""The ground-tool endpoint on loopback, fed synthetic samples: MAVProxy connecting in MAVLink 1
from its own port, a client made of our own codec checking each answer of each microservice,
and the streams' two clocks. ``test_ground_descent.py`` watches real descents.

The station signs (as ``pdg vehicle`` does by default); MAVProxy holds no key.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import importlib.util
import math
import os
import queue
import re
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pdg.cli import build_parser
from protocol.codec import Codec, CommandAck, Decoded, Other, PositionPart
from protocol.dialect.generated import pdg as mav
from protocol.links import LinkOptions
from protocol.messages import Heartbeat, VehicleState
from protocol.signing import Signing
from sim_vehicle.app import VehicleRunConfig, fly_all, ground_station
from sim_vehicle.ground import GROUND_LINK_ID, WALL_INTERVALS_S, GroundSample, GroundStation
from sim_vehicle.ground_view import FlightMode
from sim_vehicle.scenario import load_scenario
from tests.pdg_command import stop_group

SYSTEM_ID = 7
PARAMS = {"PDG_SYSID": 7.0, "PDG_HOLD_S": 0.5, "PDG_FZ_MAX_N": 500000.0}
KEY = bytes(range(32))
SIGNING = Signing(KEY, GROUND_LINK_ID)
TOOL_SIGNING = Signing(KEY, 5)  # a keyed ground tool's
STATE = VehicleState(0.0, np.array([123.0, 456.0]), np.array([1.5, -2.5]), 1900.0, 300.0)
"""north = 123 m, down = -456 m (456 m up), moving north 1.5 m/s and down 2.5 m/s."""


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def fed(station: GroundStation, period_s: float = 0.1) -> Iterator[None]:
    """Serve ``station`` on its thread and feed it a sample every ``period_s`` from another,
    as the vehicle runtime does."""
    station.start()
    stop = threading.Event()

    def feed() -> None:
        k = 0
        while not stop.is_set():
            station.on_sample(GroundSample(replace(STATE, time_s=0.1 * k)))
            k += 1
            stop.wait(period_s)

    thread = threading.Thread(target=feed, name="feed", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=5)


def _installed(module: str, distribution: str, major: int) -> str | None:
    """Why the client cannot run here, or None when it can."""
    if importlib.util.find_spec(module) is None:
        return f"{distribution} is not installed (CI installs it)"
    version = importlib.metadata.version(distribution)
    if int(version.split(".")[0]) < major:
        return f"{distribution} {version} is older than {major}"
    return None


# --- MAVProxy ---------------------------------------------------------------------------------

POSITION_LINE = re.compile(r"LOCAL_POSITION_NED \{.*?x : (\S+), y : (\S+), z : (\S+),")
PARAM_LINE = re.compile(r"^PDG_HOLD_S\s+(\S+)\s*$")


def _lines(stream: Any, out: queue.Queue[str]) -> None:
    for line in stream:
        out.put(line.rstrip("\n"))


@contextmanager
def mavproxy(master: str, home: Path, *extra: str) -> Iterator[queue.Queue[str]]:
    """MAVProxy, headless, printing the last LOCAL_POSITION_NED and PDG_HOLD_S each second."""
    commands = "repeat add 1 status LOCAL_POSITION_NED; repeat add 1 param show PDG_HOLD_S"
    proc = subprocess.Popen(
        [sys.executable, "-u", "-m", "MAVProxy.mavproxy", f"--master={master}", *extra,
         "--non-interactive", "--daemon", "--no-state", f"--cmd={commands}"],
        cwd=home,
        env={**os.environ, "HOME": str(home), "PYTHONUNBUFFERED": "1"},
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )  # fmt: skip
    lines: queue.Queue[str] = queue.Queue()
    reader = threading.Thread(target=_lines, args=(proc.stdout, lines), daemon=True)
    reader.start()
    try:
        yield lines
    finally:
        stop_group(proc)
        reader.join(timeout=5)
        assert proc.stdout is not None
        proc.stdout.close()


def _read_position_and_hold(lines: queue.Queue[str], timeout_s: float) -> tuple[Any, Any]:
    """The first LOCAL_POSITION_NED [x, y, z] and PDG_HOLD_S that MAVProxy prints."""
    position = hold = None
    seen: list[str] = []
    deadline = time.monotonic() + timeout_s
    while (position is None or hold is None) and time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.2)
        except queue.Empty:
            continue
        seen.append(line)
        if (m := POSITION_LINE.search(line)) is not None:
            position = [float(v) for v in m.groups()]
        elif (m := PARAM_LINE.match(line)) is not None:
            hold = float(m.group(1))
    assert position is not None, "\n".join(seen)
    assert hold is not None, "\n".join(seen)
    return position, hold


@pytest.mark.timeout(60)
def test_mavproxy_connecting_in_mavlink1_reads_position_and_parameters(tmp_path: Path) -> None:
    """MAVProxy sends first from its own port (``udpout``), told to speak MAVLink 1: the station
    hears it and answers in MAVLink 2, and it reads the station's position and parameters."""
    why = _installed("MAVProxy", "MAVProxy", 1)
    if why is not None:
        pytest.skip(why)
    with GroundStation(SYSTEM_ID, ("127.0.0.1", 0), None, SIGNING, params=PARAMS) as station:
        master = f"udpout:127.0.0.1:{station.local_address[1]}"
        with fed(station), mavproxy(master, tmp_path, "--mavversion=1.0") as lines:
            position, hold = _read_position_and_hold(lines, timeout_s=40)
    assert position == pytest.approx([123.0, 0.0, -456.0])
    assert hold == pytest.approx(0.5)
    counters = station.counters
    assert counters.answered["FILE_TRANSFER_PROTOCOL:4"] >= 1  # its MAVFTP param.pck: NAKed
    assert counters.answered["PARAM_REQUEST_LIST"] >= 1  # ... so it fell back
    assert counters.unsigned["PARAM_REQUEST_LIST"] >= 1  # MAVProxy has no key
    # Its MAVLink 1 frames, if any reached the station before it switched, are all it
    # rejected. How many there are depends on timing: under load none have (seen in CI runs of
    # the whole suite), so the count is not asserted.
    assert set(counters.rejected) <= {"mavlink1"}
    assert counters.errors == {}


# --- the protocol, with our codec as the ground tool ------------------------------------------


class Tool:
    """A minimal ground tool: our codec (255/190, as MAVSDK/QGC use) and a UDP socket;
    by default it holds the station's key (signing as link 5), ``signing=None``: no key."""

    def __init__(self, station: GroundStation, signing: Signing | None = TOOL_SIGNING) -> None:
        self.station = station
        self.codec = Codec(255, 190, signing)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)

    @property
    def address(self) -> tuple[str, int]:
        host, port = self.sock.getsockname()
        return str(host), int(port)

    def send_frame(self, frame: bytes) -> None:
        before = sum(self.station.counters.received.values())
        before += sum(self.station.counters.rejected.values())
        self.sock.sendto(frame, self.station.local_address)
        for _ in range(200):  # loopback delivers at once; poll until the station has it
            self.station.poll()
            after = sum(self.station.counters.received.values())
            if after + sum(self.station.counters.rejected.values()) > before:
                return
            threading.Event().wait(0.005)
        raise AssertionError("the station never read the frame")

    def send(self, name: str, **fields: Any) -> None:
        self.send_frame(self.codec.encode_raw(name, **fields))

    def recv(self, n: int) -> list[Decoded]:
        """The next ``n`` frames that are not HEARTBEATs (the ``station`` fixture streams
        nothing else unasked)."""
        out: list[Decoded] = []
        while len(out) < n:
            decoded = self.codec.decode(self.sock.recvfrom(65535)[0])
            if not isinstance(decoded.message, Heartbeat):
                out.append(decoded)
        return out

    def command(self, command: int, *params: float) -> list[Decoded]:
        p = [*params, *([0.0] * (7 - len(params)))]
        self.send(
            "COMMAND_LONG",
            target_system=SYSTEM_ID,
            target_component=1,
            command=command,
            confirmation=0,
            param1=p[0], param2=p[1], param3=p[2], param4=p[3], param5=p[4], param6=p[5],
            param7=p[6],
        )  # fmt: skip
        replies = [self.recv(1)[0]]
        while not _is_ack(replies[-1]):
            replies.append(self.recv(1)[0])
        return replies

    def close(self) -> None:
        self.sock.close()


def _is_ack(decoded: Decoded) -> bool:
    msg = decoded.message
    return isinstance(msg, CommandAck) or (isinstance(msg, Other) and msg.name == "COMMAND_ACK")


def _ack(decoded: Decoded) -> tuple[int, int]:
    msg = decoded.message
    if isinstance(msg, CommandAck):
        return int(msg.command), int(msg.result)
    assert isinstance(msg, Other), msg
    assert msg.name == "COMMAND_ACK", msg
    return int(msg.fields["command"]), int(msg.fields["result"])


def _other(decoded: Decoded, name: str) -> dict[str, Any]:
    msg = decoded.message
    assert isinstance(msg, Other), msg
    assert msg.name == name, msg
    return dict(msg.fields)


@pytest.fixture
def station() -> Iterator[GroundStation]:
    with GroundStation(SYSTEM_ID, ("127.0.0.1", 0), None, SIGNING, params=PARAMS) as s:
        for msg_id in WALL_INTERVALS_S:  # only HEARTBEAT streams unasked
            s.set_interval(msg_id, -1)
        yield s


@pytest.fixture
def tool(station: GroundStation) -> Iterator[Tool]:
    t = Tool(station)
    try:
        yield t
    finally:
        t.close()


@pytest.mark.timeout(20)
def test_parameters_are_listed_read_and_read_only(tool: Tool) -> None:
    tool.send("PARAM_REQUEST_LIST", target_system=SYSTEM_ID, target_component=0)
    values = [_other(d, "PARAM_VALUE") for d in tool.recv(len(PARAMS))]
    assert {v["param_id"]: v["param_value"] for v in values} == pytest.approx(PARAMS)
    assert [v["param_index"] for v in values] == [0, 1, 2]
    assert {v["param_count"] for v in values} == {3}

    tool.send("PARAM_REQUEST_READ", target_system=SYSTEM_ID, target_component=1,
              param_id=b"PDG_HOLD_S", param_index=-1)  # fmt: skip
    assert _other(tool.recv(1)[0], "PARAM_VALUE")["param_index"] == 1
    tool.send("PARAM_REQUEST_READ", target_system=SYSTEM_ID, target_component=1,
              param_id=b"", param_index=2)  # fmt: skip
    assert _other(tool.recv(1)[0], "PARAM_VALUE")["param_id"] == "PDG_FZ_MAX_N"

    tool.send("PARAM_SET", target_system=SYSTEM_ID, target_component=1, param_id=b"PDG_HOLD_S",
              param_value=9.0, param_type=mav.MAV_PARAM_TYPE_REAL32)  # fmt: skip
    error, value = tool.recv(2)
    assert _other(error, "PARAM_ERROR")["error"] == mav.MAV_PARAM_ERROR_READ_ONLY
    assert _other(value, "PARAM_VALUE")["param_value"] == 0.5  # unchanged

    tool.send("PARAM_REQUEST_READ", target_system=SYSTEM_ID, target_component=1,
              param_id=b"NOPE", param_index=-1)  # fmt: skip
    error = _other(tool.recv(1)[0], "PARAM_ERROR")  # not silence: MAVSDK would retry
    assert (error["param_id"], error["error"]) == ("NOPE", mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)
    tool.send("PARAM_REQUEST_READ", target_system=SYSTEM_ID, target_component=1,
              param_id=b"", param_index=3)  # fmt: skip
    error = _other(tool.recv(1)[0], "PARAM_ERROR")
    assert (error["param_index"], error["error"]) == (3, mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)
    tool.send("PARAM_SET", target_system=SYSTEM_ID, target_component=1, param_id=b"NOPE",
              param_value=1.0, param_type=mav.MAV_PARAM_TYPE_REAL32)  # fmt: skip
    error = _other(tool.recv(1)[0], "PARAM_ERROR")
    assert (error["param_id"], error["error"]) == ("NOPE", mav.MAV_PARAM_ERROR_DOES_NOT_EXIST)
    assert tool.station.counters.answered["PARAM_REQUEST_READ:unknown"] == 2


ACCEPTED, DENIED, UNSUPPORTED = 0, 2, 3


@pytest.mark.timeout(20)
@pytest.mark.parametrize(
    ("command", "params", "result", "also"),
    [
        (512, (148.0,), ACCEPTED, "AUTOPILOT_VERSION"),  # MAVSDK on connect
        (512, (242.0,), ACCEPTED, "HOME_POSITION"),  # MAVSDK's telemetry plugin
        (410, (), ACCEPTED, "HOME_POSITION"),  # MAVProxy: GET_HOME_POSITION
        (520, (1.0,), ACCEPTED, "AUTOPILOT_VERSION"),  # REQUEST_AUTOPILOT_CAPABILITIES
        (512, (1.0,), ACCEPTED, "SYS_STATUS"),
        (512, (245.0,), ACCEPTED, "EXTENDED_SYS_STATE"),
        (512, (49.0,), ACCEPTED, "GPS_GLOBAL_ORIGIN"),
        (512, (300.0,), ACCEPTED, "PROTOCOL_VERSION"),
        (512, (30.0,), UNSUPPORTED, None),  # ATTITUDE: not before the first sample
        (512, (26.0,), UNSUPPORTED, None),  # SCALED_IMU: not simulated
        (512, (float("nan"),), UNSUPPORTED, None),
        (519, (), ACCEPTED, "PROTOCOL_VERSION"),  # QGroundControl on connect
        (510, (32.0,), ACCEPTED, "MESSAGE_INTERVAL"),  # GET_MESSAGE_INTERVAL
        (511, (32.0, 200_000.0), ACCEPTED, None),  # SET_MESSAGE_INTERVAL LOCAL_POSITION_NED
        (511, (30.0, 200_000.0), ACCEPTED, None),  # ... ATTITUDE
        (511, (26.0, 200_000.0), UNSUPPORTED, None),
        (300, (), DENIED, None),  # MISSION_START: only over the guidance link
        (185, (1.0,), DENIED, None),  # DO_FLIGHTTERMINATION: likewise
        (400, (1.0,), UNSUPPORTED, None),  # arm: signed, but nothing to arm here
        (176, (1.0, 4.0), UNSUPPORTED, None),  # DO_SET_MODE: likewise
    ],
)
def test_commands_are_acknowledged(
    tool: Tool, command: int, params: tuple[float, ...], result: int, also: str | None
) -> None:
    *others, ack = tool.command(command, *params)
    assert _ack(ack) == (command, result)  # and addressed to the tool, or it would not decode
    names = [d.message.name for d in others if isinstance(d.message, Other)]
    assert names == ([also] if also else [])


@pytest.mark.timeout(20)
def test_mission_ping_timesync_and_ftp_are_answered(tool: Tool) -> None:
    tool.send("MISSION_REQUEST_LIST", target_system=SYSTEM_ID, target_component=1,
              mission_type=0)  # fmt: skip
    count = _other(tool.recv(1)[0], "MISSION_COUNT")
    assert (count["count"], count["target_system"], count["target_component"]) == (0, 255, 190)

    tool.send("PING", time_usec=123456, seq=9, target_system=0, target_component=0)
    ping = _other(tool.recv(1)[0], "PING")
    assert (ping["time_usec"], ping["seq"], ping["target_system"]) == (123456, 9, 255)

    tool.send("TIMESYNC", tc1=0, ts1=777)
    sync = _other(tool.recv(1)[0], "TIMESYNC")
    assert sync["ts1"] == 777
    assert sync["tc1"] > 0

    # MAVProxy's first request: open @PARAM/param.pck for reading (seq 5, session 3).
    path = b"@PARAM/param.pck?withdefaults=1"
    request = bytes([5, 0, 3, 4, len(path), 0, 0, 0, 0, 0, 0, 0]) + path
    tool.send("FILE_TRANSFER_PROTOCOL", target_network=0, target_system=SYSTEM_ID,
              target_component=1, payload=list(request.ljust(251, b"\0")))  # fmt: skip
    nak = bytes(_other(tool.recv(1)[0], "FILE_TRANSFER_PROTOCOL")["payload"])
    seq, session, opcode, size, req_opcode = nak[0] | nak[1] << 8, nak[2], nak[3], nak[4], nak[5]
    assert (seq, session, opcode, size, req_opcode, nak[12]) == (6, 3, 129, 1, 4, 10)


MISSION_DENIED = 14


@pytest.mark.timeout(20)
def test_a_tool_without_the_key_reads_but_changes_nothing(station: GroundStation) -> None:
    """Unsigned requests are served, but only those that read: the writes are DENIED."""
    tool = Tool(station, signing=None)
    try:
        tool.send("PARAM_REQUEST_READ", target_system=SYSTEM_ID, target_component=1,
                  param_id=b"PDG_HOLD_S", param_index=-1)  # fmt: skip
        (value,) = tool.recv(1)
        assert value.signed  # what it hears is signed all the same
        assert _other(value, "PARAM_VALUE")["param_value"] == 0.5
        *_, ack = tool.command(512, 148.0)  # REQUEST_MESSAGE AUTOPILOT_VERSION
        assert _ack(ack) == (512, ACCEPTED)
        *_, ack = tool.command(519)  # REQUEST_PROTOCOL_VERSION: read-only
        assert _ack(ack) == (519, ACCEPTED)
        *_, ack = tool.command(511, 30.0, 500_000.0)  # SET_MESSAGE_INTERVAL: read-only too
        assert _ack(ack) == (511, ACCEPTED)
        *_, ack = tool.command(400, 1.0)  # arm: would change the flight
        assert _ack(ack) == (400, DENIED)
        *_, ack = tool.command(176, 1.0, 4.0)  # DO_SET_MODE: likewise
        assert _ack(ack) == (176, DENIED)
        tool.send("MISSION_COUNT", target_system=SYSTEM_ID, target_component=1, count=0,
                  mission_type=0)  # fmt: skip
        assert _other(tool.recv(1)[0], "MISSION_ACK")["type"] == MISSION_DENIED
        tool.send("MISSION_CLEAR_ALL", target_system=SYSTEM_ID, target_component=1,
                  mission_type=0)  # fmt: skip
        assert _other(tool.recv(1)[0], "MISSION_ACK")["type"] == MISSION_DENIED
        station.on_sample(GroundSample(STATE))
        assert station.counters.sent["LOCAL_POSITION_NED"] == 1  # still streamed
    finally:
        tool.close()
    assert station.counters.unsigned == {
        "PARAM_REQUEST_READ": 1, "COMMAND_LONG": 5, "MISSION_COUNT": 1, "MISSION_CLEAR_ALL": 1,
    }  # fmt: skip
    assert station.counters.rejected == {}


@pytest.mark.timeout(20)
def test_badly_signed_and_replayed_frames_are_dropped(station: GroundStation) -> None:
    """A frame signed with another key, or one heard before, gets no answer, and its sender is
    not learned as a peer."""
    forger, keyed = Tool(station, Signing(bytes(reversed(KEY)), 5)), Tool(station)
    try:
        forger.send("PARAM_REQUEST_LIST", target_system=SYSTEM_ID, target_component=0)
        frame = keyed.codec.encode_raw(
            "PARAM_REQUEST_LIST", target_system=SYSTEM_ID, target_component=0
        )
        keyed.send_frame(frame)
        assert len(keyed.recv(len(PARAMS))) == len(PARAMS)
        keyed.send_frame(frame)  # recorded and sent again
        assert station.peers == ("{}:{}".format(*keyed.address),)
    finally:
        forger.close()
        keyed.close()
    assert station.counters.rejected == {"bad_signature": 1, "replay": 1}
    assert station.counters.answered == {"PARAM_REQUEST_LIST": 1}
    assert station.counters.sent == {"PARAM_VALUE": len(PARAMS)}
    assert station.counters.unsigned == {}


@pytest.mark.timeout(20)
def test_without_a_key_nothing_is_signed_and_everything_is_served() -> None:
    with GroundStation(SYSTEM_ID, remote=None, params=PARAMS) as station:
        tool = Tool(station, signing=None)
        try:
            *_, ack = tool.command(511, 32.0, 200_000.0)
            assert _ack(ack) == (511, ACCEPTED)
            assert not ack.signed
        finally:
            tool.close()
        assert station.counters.unsigned == {}


@pytest.mark.timeout(20)
def test_sim_clock_streams_follow_the_samples_and_wall_clock_streams_the_clock() -> None:
    """Whatever the wall clock does, every sample's position goes out, BATTERY_STATUS once a
    sim second, a requested 150 ms interval averages 150 ms, and the final state always goes;
    HEARTBEAT and SYS_STATUS follow the wall clock, and a mode change goes out at once."""
    now = [100.0]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(2.0)
        with GroundStation(
            SYSTEM_ID, ("127.0.0.1", 0), gcs.getsockname(), SIGNING, clock=lambda: now[0]
        ) as station:
            station.poll()
            sent = station.counters.sent
            assert (sent["HEARTBEAT"], sent["SYS_STATUS"], sent["EXTENDED_SYS_STATE"]) == (1, 1, 1)
            assert station.set_interval(mav.MAVLINK_MSG_ID_ATTITUDE, 150_000) == ACCEPTED
            for k in range(30):  # 3 sim seconds, fed in a burst: no wall time passes
                station.on_sample(GroundSample(replace(STATE, time_s=0.1 * k)))
            assert sent["LOCAL_POSITION_NED"] == sent["GLOBAL_POSITION_INT"] == 30
            assert sent["BATTERY_STATUS"] == 3  # t = 0, 1, 2 s
            assert sent["ATTITUDE"] == 20  # every 150 ms on average over 3 s
            station.on_sample(GroundSample(replace(STATE, time_s=3.05), final=True))
            assert (sent["BATTERY_STATUS"], sent["ATTITUDE"]) == (4, 21)  # the final state
            station.poll()
            assert sent["HEARTBEAT"] == 1  # no wall time passed
            station.set_mode(FlightMode.GUIDED)
            assert (sent["HEARTBEAT"], sent["EXTENDED_SYS_STATE"]) == (2, 2)
            station.set_mode(FlightMode.GUIDED)  # no change: nothing sent
            assert sent["HEARTBEAT"] == 2
            now[0] += 1.0
            station.poll()
            assert (sent["HEARTBEAT"], sent["SYS_STATUS"]) == (3, 2)
            client = Codec(255, 190, Signing(KEY))  # a keyed GCS: verifies every frame
            raw_frames = [gcs.recvfrom(65535)[0] for _ in range(sum(sent.values()))]
            frames = [client.decode(frame) for frame in raw_frames]
            assert all(d.signed for d in frames)
            assert {d.system_id for d in frames} == {SYSTEM_ID}
            positions = [d.message for d in frames if isinstance(d.message, PositionPart)]
            assert [p.time_ms for p in positions] == [100 * k for k in range(30)] + [3050]
            assert positions[0].r_m.tolist() == [123.0, 456.0]  # north 123, down -456
            raw = mav.MAVLink(None)  # HEARTBEAT decodes to the domain's Heartbeat: read it raw
            beats = [m for d in raw_frames for m in raw.parse_buffer(d) or []
                     if m.get_type() == "HEARTBEAT"]  # fmt: skip
            assert [b.custom_mode for b in beats] == [
                FlightMode.STANDBY.custom_mode,
                *[FlightMode.GUIDED.custom_mode] * 2,
            ]
            assert beats[1].base_mode == 1 | 8 | 128  # custom mode, guided, armed


def _global(frames: list[Decoded]) -> list[dict[str, Any]]:
    return [
        dict(d.message.fields)
        for d in frames
        if isinstance(d.message, Other) and d.message.name == "GLOBAL_POSITION_INT"
    ]


@pytest.mark.timeout(20)
def test_global_position_attitude_thrust_and_propellant_match_the_sample() -> None:
    from sim_vehicle.ground import GroundVehicle
    from sim_vehicle.site import LandingSite

    site = LandingSite(10.0, 20.0, -1000.0, 3_389_500.0)
    vehicle = GroundVehicle(site, propellant_kg=600.0, fz_max_n=1000.0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(2.0)
        with GroundStation(SYSTEM_ID, remote=gcs.getsockname(), vehicle=vehicle) as station:
            station.on_sample(GroundSample(STATE, (300.0, 400.0), (300.0, 400.0)))
            client = Codec(255, 190)
            frames = [client.decode(gcs.recvfrom(65535)[0])
                      for _ in range(sum(station.counters.sent.values()))]  # fmt: skip
    (position,) = _global(frames)
    lat = 10.0 + math.degrees(123.0 / 3_389_500.0)  # 123 m north on Mars
    assert position["lat"] == round(lat * 1e7)
    assert position["lon"] == 20 * 10**7
    assert (position["alt"], position["relative_alt"]) == (-544_000, 456_000)  # mm
    assert (position["vx"], position["vy"], position["vz"]) == (150, 0, 250)  # cm/s NED
    by_name = {d.message.name: dict(d.message.fields) for d in frames
               if isinstance(d.message, Other)}  # fmt: skip
    assert by_name["ATTITUDE"]["pitch"] == pytest.approx(-math.atan2(300.0, 400.0))
    assert by_name["BATTERY_STATUS"]["battery_remaining"] == 50  # 300 of 600 kg left
    assert by_name["BATTERY_STATUS"]["voltages"][0] == 0xFFFF  # unknown, not 65.535 V
    assert by_name["VFR_HUD"]["throttle"] == 40
    named = [d.message for d in frames if isinstance(d.message, Other)]
    thrust = [m.fields for m in named if m.name == "NAMED_VALUE_FLOAT"]
    assert [(t["name"], t["value"]) for t in thrust] == [
        ("FX_CMD", 300.0),
        ("FZ_CMD", 400.0),
        ("FX", 300.0),
        ("FZ", 400.0),
    ]


@pytest.mark.timeout(20)
def test_mavlink1_and_misaddressed_senders_become_peers(station: GroundStation) -> None:
    tool = Tool(station)
    try:
        v1 = mav.MAVLink(None, 255, 190)
        tool.send_frame(v1.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(v1, force_mavlink1=True))
        assert station.counters.rejected["mavlink1"] == 1
        assert station.peers == ("{}:{}".format(*tool.address),)
        station.on_sample(GroundSample(STATE))  # streams to the peer: it hears MAVLink 2
        first = tool.sock.recvfrom(65535)[0]
        assert first[0] == 0xFD
        tool.send("PARAM_REQUEST_LIST", target_system=SYSTEM_ID + 1, target_component=0)
        assert station.counters.rejected["wrong_target"] == 1
        assert station.counters.sent["PARAM_VALUE"] == 0
    finally:
        tool.close()


@pytest.mark.timeout(20)
def test_on_sample_never_raises(station: GroundStation) -> None:
    bad = replace(STATE, r_m=np.array([math.nan, 1.0]))
    tool = Tool(station)
    try:
        tool.send("HEARTBEAT", type=6, autopilot=8, base_mode=0, custom_mode=0,
                  system_status=0, mavlink_version=3)  # fmt: skip
        station.on_sample(GroundSample(bad))
        assert station.counters.errors["encode"] == 2  # LOCAL_ and GLOBAL_POSITION_INT
        tool.send_frame(b"\xfd garbage")
        assert station.counters.rejected["truncated"] == 1
        station.on_sample(GroundSample(STATE))
        assert station.counters.sent["LOCAL_POSITION_NED"] == 1
    finally:
        tool.close()
    broken = GroundStation(SYSTEM_ID, remote=None, clock=lambda: 1 / 0)
    with broken:
        broken.poll()
        assert broken.counters.errors["internal"] == 1
    broken.poll()  # closed: a no-op


@pytest.mark.timeout(20)
def test_vehicle_command_wires_a_station_per_ic(mavlink_key: str) -> None:
    args = build_parser().parse_args(["vehicle", "--gcs-udp", "127.0.0.1:14550"])
    assert args.gcs_udp == ("127.0.0.1", 14550)
    assert build_parser().parse_args(["vehicle"]).gcs_udp is None
    scenario = load_scenario()
    with ground_station(VehicleRunConfig(), scenario, 2, 3) as none:
        assert none is None
    config = VehicleRunConfig(gcs_udp=("127.0.0.1", 14550), hold_s=0.7)
    with ground_station(config, scenario, 2, 3) as station:
        assert station is not None
        assert station.remote == "127.0.0.1:14552"
        assert station.codec.system_id == 3
        assert station.local_address[0] == "127.0.0.1"
        assert station.codec.signing == Signing(bytes.fromhex(mavlink_key), GROUND_LINK_ID)
    insecure = replace(config, link=LinkOptions(no_signing=True))
    with ground_station(insecure, scenario, 2, 3) as station:
        assert station is not None
        assert station.codec.signing is None


@pytest.mark.timeout(120)
def test_a_flown_vehicle_streams_its_trajectory_to_a_gcs(tmp_path: Path, mavlink_key: str) -> None:
    """End to end: guidance service (UDP) + ``fly_all`` with ``gcs_udp``; what a GCS hears lies
    on the flown trajectory, and the summary carries the station's counters."""
    from tests.integration.conftest import start_service

    service = start_service(tmp_path, transport="udp")
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
            gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            gcs.bind(("127.0.0.1", 0))
            link = LinkOptions(transport="udp", udp_service=("127.0.0.1", service.port))
            config = VehicleRunConfig(
                case_id=2,
                ics=(0,),
                out_dir=tmp_path,
                link=link,
                gcs_udp=gcs.getsockname(),
                gcs_linger_s=0.0,
            )
            frames: list[bytes] = []
            done = threading.Event()
            gcs.settimeout(0.1)

            def read() -> None:  # lockstep streams faster than a socket buffer holds
                while not done.is_set():
                    with contextlib.suppress(TimeoutError):
                        frames.append(gcs.recv(65535))

            reader = threading.Thread(target=read, daemon=True)
            reader.start()
            try:
                (summary,) = fly_all(config, threading.Event())
                time.sleep(0.5)  # loopback delivers at once; let the reader catch up
            finally:
                done.set()
                reader.join(timeout=5)
    finally:
        service.stop()
    assert summary.error is None, summary.error
    record = summary.as_dict()
    client = Codec(255, 190, Signing(bytes.fromhex(mavlink_key)))  # verifies what it hears
    messages = [client.decode(frame).message for frame in frames]
    positions = [m for m in messages if isinstance(m, PositionPart)]
    assert positions, record["ground"]
    with np.load(tmp_path / f"{record['vehicle']}.npz") as flown:
        r_m = flown["r_m"]
    for part in positions:
        k = round(part.time_ms / 100)  # the sample index at dt = 0.1 s
        np.testing.assert_allclose(part.r_m, r_m[k], rtol=1e-6)
    assert record["ground"]["sent"]["LOCAL_POSITION_NED"] == len(positions)
    assert record["ground"]["errors"] == {}
