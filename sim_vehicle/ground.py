"""A UDP MAVLink 2 endpoint for ground tools (MAVProxy, QGroundControl, MAVSDK), apart from the
guidance link: what the vehicle shows a ground station, from process start to after touchdown.

Two clocks.

- On the sim clock, fed by the vehicle once per control sample (:meth:`GroundStation.on_sample`):
  LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD and the thrust (NAMED_VALUE_FLOAT
  ``FX_CMD``, ``FZ_CMD``, ``FX``, ``FZ``: commanded and applied, N, over the sample just flown)
  every sample, and BATTERY_STATUS (propellant) every sim second. A requested interval is in
  sim time, so at speed 1 the stream is exactly 10 Hz whatever the wall clock does; the final
  state of the descent is always sent.
- On the wall clock, from the station's own thread (:meth:`GroundStation.start`), so that the
  vehicle is visible before its descent starts and after it ends: HEARTBEAT (1 Hz, and at each
  mode change), SYS_STATUS and EXTENDED_SYS_STATE (1 Hz), HOME_POSITION and GPS_GLOBAL_ORIGIN
  (every 5 s, and on request). Requests are answered as they arrive
  (:mod:`sim_vehicle.ground_services`).

Modes, landed state, attitude and propellant are those of :mod:`sim_vehicle.ground_view`; the
geodetic position is :mod:`sim_vehicle.site`'s. Telemetry goes to ``remote`` (like an
autopilot's ``udpout`` to a GCS on 14550) and to every ground tool heard from recently.

Signing. Ground tools usually hold no key, so with a key configured (``signing``) the station
signs everything it sends (link id :data:`GROUND_LINK_ID`; unkeyed MAVLink 2 parsers read
signed frames as usual), rejects frames with a bad signature or a replayed timestamp (counted
in ``rejected``, the sender not learned), and takes an unsigned frame as from an unkeyed tool
(counted in ``unsigned``) for read-only requests only. Without ``signing``
(``--insecure-no-signing``) nothing is signed and every request is served.

Frames the codec rejects are counted by reason. A MAVLink 1 frame or one addressed to another
system still makes its sender a peer, so a tool that starts in MAVLink 1 hears the station's
MAVLink 2 and switches. Every public method is thread-safe (one lock); none raises: failures
are counted in ``counters.errors``.
"""

from __future__ import annotations

import functools
import logging
import math
import socket
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from protocol.closing import Closing
from protocol.codec import Codec, Decoded
from protocol.dialect.generated import pdg as mav
from protocol.errors import DecodeError, EncodeError, TransportError, TransportTimeout
from protocol.messages import StatusText, VehicleState
from protocol.signing import Signing
from protocol.udp_transport import UdpServiceTransport, format_peer
from sim_vehicle.ground_services import (
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_UNSUPPORTED,
    GroundServices,
    decoded_name,
)
from sim_vehicle.ground_view import (
    LANDED_IN_AIR,
    LANDED_ON_GROUND,
    FlightMode,
    pitch_rad,
    propellant_percent,
)
from sim_vehicle.scenario import Scenario
from sim_vehicle.site import LandingSite, geodetic_of

log = logging.getLogger(__name__)

Address = tuple[str, int]

GROUND_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1: MAVSDK looks for an autopilot there
GROUND_LINK_ID = 0  # vehicle s signs its guidance link as link s (1..255): streams stay apart

EVERY_SAMPLE = 0.0
"""A sim-clock interval meaning: every control sample."""
DISABLED = -1.0
SIM_INTERVALS_S: Mapping[int, float] = {
    mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: EVERY_SAMPLE,
    mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: EVERY_SAMPLE,
    mav.MAVLINK_MSG_ID_ATTITUDE: EVERY_SAMPLE,
    mav.MAVLINK_MSG_ID_VFR_HUD: EVERY_SAMPLE,
    mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: EVERY_SAMPLE,
    mav.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
}
"""Default intervals of the sim-clock streams [sim s]."""
WALL_INTERVALS_S: Mapping[int, float] = {
    mav.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mav.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
    mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 5.0,
}
"""Default intervals of the wall-clock streams [s]; HEARTBEAT is 1 Hz, fixed."""
HEARTBEAT_S = 1.0
MIN_WALL_INTERVAL_S = 0.01
SERVE_POLL_S = 0.1
"""The station's thread looks at its stop flag at least this often [s]."""

SENSORS_PRESENT = (
    mav.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mav.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mav.MAV_SYS_STATUS_SENSOR_GPS
    | mav.MAV_SYS_STATUS_AHRS
    | mav.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mav.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mav.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mav.MAV_SYS_STATUS_SENSOR_BATTERY
)
"""What the SITL vehicle simulates: an ideal inertial and absolute navigation solution (the
truth state, reported as gyro, accelerometer, position fix and AHRS), the controllers that fly
the setpoints, the engine, and the propellant gauge (as the battery). No magnetometer (Mars
has no global field), no barometer, no fence."""
SENSORS_HEALTH = (1 << 31) - 1
"""Every sensor bit healthy: a bit reads 0 only for an error, so a sensor that is not present
reads healthy too (MAVProxy's fence and warning modules read the bits regardless)."""

UINT16_UNKNOWN = 0xFFFF
INT16_UNKNOWN = 0x7FFF


def ground_params(system_id: int, hold_s: float, scenario: Scenario) -> dict[str, float]:
    """The read-only parameters a ground tool lists: identity, failsafe, vehicle, site."""
    vehicle, mission, site = scenario.vehicle, scenario.mission, scenario.site
    return {
        "PDG_SYSID": float(system_id),
        "PDG_HOLD_S": float(hold_s),
        "PDG_WET_MASS_KG": vehicle.wet_mass_kg,
        "PDG_PROP_KG": vehicle.propellant_kg,
        "PDG_ISP_S": vehicle.isp_s,
        "PDG_FX_MAX_N": vehicle.fx_max_n,
        "PDG_FZ_MAX_N": vehicle.fz_max_n,
        "PDG_TF_S": mission.tf_s,
        "PDG_DT_S": mission.dt_s,
        "PDG_SITE_LAT": site.latitude_deg,
        "PDG_SITE_LON": site.longitude_deg,
        "PDG_SITE_ALT_M": site.altitude_m,
    }


@dataclass(frozen=True)
class GroundVehicle:
    """What the station needs to know of the vehicle: its site, initial propellant (for the
    percentage), largest vertical thrust (VFR_HUD's throttle) and control step."""

    site: LandingSite = field(default_factory=LandingSite)
    propellant_kg: float = 0.0
    fz_max_n: float = 0.0
    dt_s: float = 0.1

    @staticmethod
    def of(scenario: Scenario) -> GroundVehicle:
        v = scenario.vehicle
        return GroundVehicle(scenario.site, v.propellant_kg, v.fz_max_n, scenario.mission.dt_s)


@dataclass(frozen=True)
class GroundSample:
    """One control sample as the station streams it: the state, and the thrust commanded and
    applied over the sample just flown (None before the first); ``final``: the last state of
    the descent."""

    state: VehicleState
    commanded_n: tuple[float, float] | None = None
    applied_n: tuple[float, float] | None = None
    final: bool = False


@dataclass
class GroundCounters:
    """What the station heard and did, by MAVLink message name (or reason, for rejections)."""

    received: Counter[str] = field(default_factory=Counter)
    """Whole frames decoded, by message name."""
    answered: Counter[str] = field(default_factory=Counter)
    """Requests answered, by the request's name (COMMAND_LONG as ``COMMAND_LONG:<id>``)."""
    ignored: Counter[str] = field(default_factory=Counter)
    """Decoded frames that ask for nothing this station serves."""
    rejected: Counter[str] = field(default_factory=Counter)
    """Frames the codec refused, by :class:`~protocol.errors.DecodeError` reason."""
    unsigned: Counter[str] = field(default_factory=Counter)
    """With a key: frames taken unsigned (read-only requests), by message name."""
    sent: Counter[str] = field(default_factory=Counter)
    """Frames sent, by message name (once per destination)."""
    errors: Counter[str] = field(default_factory=Counter)
    """``send``, ``recv``, ``encode`` or ``internal`` failures."""

    def as_dict(self) -> dict[str, dict[str, int]]:
        return {name: dict(sorted(c.items())) for name, c in vars(self).items()}


def _resolve(address: Address, family: socket.AddressFamily) -> str:
    try:
        infos = socket.getaddrinfo(address[0], address[1], family, socket.SOCK_DGRAM)
    except OSError as exc:
        raise TransportError(f"cannot resolve {address}: {exc}") from None
    sockaddr = infos[0][4]
    return format_peer((str(sockaddr[0]), int(sockaddr[1])))


class GroundStation(Closing):
    """A ground-tool endpoint for vehicle ``system_id``: a context manager owning one UDP socket
    and, once :meth:`start` is called, one thread.

    ``bind``: the local address (port 0: a free one, see :attr:`local_address`). ``remote``:
    where telemetry goes unasked, typically a GCS listening on 14550; None sends only to tools
    that have sent something here. ``signing``: the key and link id to sign with and verify
    (module docstring); None: unsigned. ``params``: the read-only parameters, in index order
    (default: just ``PDG_SYSID``). ``clock``: wall time for the wall-clock streams. Tools not
    heard from for ``peer_timeout_s`` are dropped; at most ``max_peers`` are kept, and at most
    ``max_frames_per_poll`` frames are read per turn, so a flood cannot starve the streams.
    """

    def __init__(
        self,
        system_id: int,
        bind: Address = ("127.0.0.1", 0),
        remote: Address | None = ("127.0.0.1", 14550),
        signing: Signing | None = None,
        *,
        params: Mapping[str, float] | None = None,
        vehicle: GroundVehicle = GroundVehicle(),
        clock: Callable[[], float] = time.monotonic,
        peer_timeout_s: float = 10.0,
        max_peers: int = 8,
        max_frames_per_poll: int = 64,
    ) -> None:
        self.codec = Codec(system_id, GROUND_COMPONENT_ID, signing)
        # With a key, unsigned frames are read again by a codec that checks no signature.
        self._unkeyed = None if signing is None else Codec(system_id, GROUND_COMPONENT_ID)
        if params is None:
            params = {"PDG_SYSID": float(system_id)}
        self.services = GroundServices(self.codec, params, self, self._send)
        self.vehicle = vehicle
        self._clock = clock
        self._peer_timeout_s = peer_timeout_s
        self._max_peers = max_peers
        self._max_frames = max_frames_per_poll
        self.counters = GroundCounters()
        self._lock = threading.RLock()
        self._transport = UdpServiceTransport(bind)
        try:
            host = self._transport.local_address[0]
            family = socket.AF_INET6 if ":" in host else socket.AF_INET
            self.remote = None if remote is None else _resolve(remote, family)
        except BaseException:
            self._transport.close()
            raise
        self._peers: OrderedDict[str, float] = OrderedDict()
        self._sim_intervals = dict(SIM_INTERVALS_S)
        self._wall_intervals = dict(WALL_INTERVALS_S)
        self._next_sim_ms: dict[int, int] = {}
        self._last_wall: dict[int, float] = {}
        self._mode = FlightMode.STANDBY
        self._landed_state = FlightMode.STANDBY.value.landed_state
        self._last: GroundSample | None = None
        self._pitch: tuple[int, float] | None = None  # (time_ms, rad) of the last ATTITUDE
        self._closed = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- public -------------------------------------------------------------------------------

    @property
    def local_address(self) -> Address:
        """The bound (host, port): where a ground tool can send to reach this station."""
        return self._transport.local_address

    @property
    def peers(self) -> tuple[str, ...]:
        """The ground tools heard from recently, as ``"host:port"``."""
        with self._lock:
            return tuple(self._peers)

    @property
    def mode(self) -> FlightMode:
        return self._mode

    def start(self) -> None:
        """Serve on a thread of its own until :meth:`close`: requests as they arrive, and the
        wall-clock streams."""
        if self._thread is None and not self._closed:
            self._thread = threading.Thread(
                target=self._serve, name=f"ground-{self.codec.system_id}", daemon=True
            )
            self._thread.start()

    def poll(self) -> None:
        """One turn of what the thread does: answer pending requests, send what is due."""
        self._guarded(self._turn)

    def on_sample(self, sample: GroundSample) -> None:
        """Stream one control sample (sim clock: module docstring)."""
        self._guarded(lambda: self._stream(sample))

    def set_mode(self, mode: FlightMode, *, on_ground: bool | None = None) -> None:
        """The vehicle's mode now; a change goes out at once in a HEARTBEAT and an
        EXTENDED_SYS_STATE. ``on_ground`` overrides the mode's landed state (an ended descent
        is on the ground only if it reached its end)."""

        def change() -> None:
            landed = mode.value.landed_state
            if on_ground is not None:
                landed = LANDED_ON_GROUND if on_ground else LANDED_IN_AIR
            if mode is self._mode and landed == self._landed_state:
                return
            self._mode, self._landed_state = mode, landed
            now = self._clock()
            self._broadcast(self._heartbeat(), "HEARTBEAT")
            self._last_wall[mav.MAVLINK_MSG_ID_HEARTBEAT] = now
            self._broadcast(self._extended_sys_state(), "EXTENDED_SYS_STATE")

        self._guarded(change)

    def status_text(self, severity: int, text: str) -> None:
        """A STATUSTEXT to every ground tool (the vehicle's events)."""

        def send() -> None:
            for frame in self.codec.encode(StatusText(severity, text)):
                self._broadcast(frame, "STATUSTEXT")

        self._guarded(send)

    def close(self) -> None:
        self._closed = True
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5 * SERVE_POLL_S + 1.0)
        with self._lock:
            self._transport.close()

    # --- the thread -------------------------------------------------------------------------

    def _serve(self) -> None:
        while not self._stop.is_set():
            self.poll()
            wait = min(self._seconds_to_next_wall(), SERVE_POLL_S)
            try:
                datagram = self._transport.recv(max(wait, 0.0))
            except TransportTimeout:
                continue
            except TransportError:
                if self._stop.is_set():
                    return
                with self._lock:
                    self.counters.errors["recv"] += 1
                self._stop.wait(SERVE_POLL_S)
                continue
            self._guarded(functools.partial(self._handle, datagram.payload, datagram.peer,
                                            self._clock()))  # fmt: skip

    def _seconds_to_next_wall(self) -> float:
        with self._lock:
            now = self._clock()
            due = [self._last_wall.get(mav.MAVLINK_MSG_ID_HEARTBEAT, -math.inf) + HEARTBEAT_S]
            for msg_id, interval in self._wall_intervals.items():
                if interval > 0.0:
                    due.append(self._last_wall.get(msg_id, -math.inf) + interval)
            return min(due) - now

    def _guarded(self, action: Callable[[], None]) -> None:
        if self._closed:
            return
        with self._lock:
            try:
                action()
            except Exception:  # the vehicle must never see a ground-tool failure
                if not self.counters.errors["internal"]:
                    log.exception("ground station %d failed", self.codec.system_id)
                self.counters.errors["internal"] += 1

    def _turn(self) -> None:
        now = self._clock()
        self._drain(now)
        self._expire_peers(now)
        if self._wall_due(mav.MAVLINK_MSG_ID_HEARTBEAT, HEARTBEAT_S, now):
            self._broadcast(self._heartbeat(), "HEARTBEAT")
        for msg_id, interval in self._wall_intervals.items():
            if self._wall_due(msg_id, interval, now):
                self._broadcast(self._wall_message(msg_id), mav.mavlink_map[msg_id].msgname)

    def _wall_due(self, msg_id: int, interval_s: float, now: float) -> bool:
        last = self._last_wall.get(msg_id)
        if interval_s <= 0.0 or (last is not None and now - last < interval_s - 1e-9):
            return False
        self._last_wall[msg_id] = now
        return True

    # --- the sim-clock streams ----------------------------------------------------------------

    def _sim_due(self, msg_id: int, t_ms: int, final: bool) -> bool:
        interval = self._sim_intervals[msg_id]
        if interval < 0.0:
            return False
        if final or interval == EVERY_SAMPLE:
            return True
        step = max(round(interval * 1000.0), 1)
        nxt = self._next_sim_ms.get(msg_id)
        if nxt is not None and t_ms < nxt:
            return False
        nxt = t_ms + step if nxt is None or nxt + step <= t_ms else nxt + step
        self._next_sim_ms[msg_id] = nxt
        return True

    def _stream(self, sample: GroundSample) -> None:
        self._last = sample
        t_ms = round(sample.state.time_s * 1000.0)
        for msg_id, encode in self._SIM_ENCODERS.items():
            if not self._sim_due(msg_id, t_ms, sample.final):
                continue
            try:
                frames = encode(self, sample)
            except (EncodeError, ValueError, OverflowError):  # non-finite, or past the field
                self.counters.errors["encode"] += 1
                self._next_sim_ms.pop(msg_id, None)  # the next sample may do better
                continue
            name = mav.mavlink_map[msg_id].msgname
            for frame in frames:
                self._broadcast(frame, name)

    def _local_position(self, sample: GroundSample) -> list[bytes]:
        return [self.codec.encode_position(sample.state)]

    def _global_position(self, sample: GroundSample) -> list[bytes]:
        s = sample.state
        g = geodetic_of(self.vehicle.site, float(s.r_m[0]), float(s.r_m[1]))
        vx, vz = float(s.v_m_s[0]), float(s.v_m_s[1])
        return [
            self.codec.encode_raw(
                "GLOBAL_POSITION_INT",
                time_boot_ms=round(s.time_s * 1000.0),
                lat=round(g.latitude_deg * 1e7),
                lon=round(g.longitude_deg * 1e7),
                alt=round(g.altitude_m * 1000.0),
                relative_alt=round(float(s.r_m[1]) * 1000.0),
                vx=round(vx * 100.0),
                vy=0,
                vz=round(-vz * 100.0),
                hdg=0,  # heading north, downrange (sim_vehicle.ground_view)
            )
        ]

    def _attitude(self, sample: GroundSample) -> list[bytes]:
        t_ms = round(sample.state.time_s * 1000.0)
        pitch = 0.0 if sample.applied_n is None else pitch_rad(*sample.applied_n)
        rate = 0.0
        if self._pitch is not None and t_ms > self._pitch[0]:
            rate = (pitch - self._pitch[1]) / ((t_ms - self._pitch[0]) / 1000.0)
        self._pitch = (t_ms, pitch)
        return [
            self.codec.encode_raw(
                "ATTITUDE", time_boot_ms=t_ms, roll=0.0, pitch=pitch, yaw=0.0,
                rollspeed=0.0, pitchspeed=rate, yawspeed=0.0,
            )
        ]  # fmt: skip

    def _vfr_hud(self, sample: GroundSample) -> list[bytes]:
        s = sample.state
        fz = 0.0 if sample.applied_n is None else sample.applied_n[1]
        fz_max = self.vehicle.fz_max_n
        throttle = 0 if fz_max <= 0.0 else max(0, min(100, round(100.0 * fz / fz_max)))
        speed = float(math.hypot(*s.v_m_s))
        return [
            self.codec.encode_raw(
                "VFR_HUD",
                airspeed=speed,
                groundspeed=abs(float(s.v_m_s[0])),
                heading=0,
                throttle=throttle,
                alt=self.vehicle.site.altitude_m + float(s.r_m[1]),
                climb=float(s.v_m_s[1]),
            )
        ]

    def _thrust(self, sample: GroundSample) -> list[bytes]:
        if sample.commanded_n is None or sample.applied_n is None:
            return []
        t_ms = round(sample.state.time_s * 1000.0)
        values = (*sample.commanded_n, *sample.applied_n)
        return [
            self.codec.encode_raw("NAMED_VALUE_FLOAT", time_boot_ms=t_ms, name=name, value=value)
            for name, value in zip((b"FX_CMD", b"FZ_CMD", b"FX", b"FZ"), values, strict=True)
        ]

    def _percent(self) -> int:
        if self._last is None or self.vehicle.propellant_kg <= 0.0:
            return -1
        return propellant_percent(self._last.state.propellant_kg, self.vehicle.propellant_kg)

    def _battery(self, sample: GroundSample) -> list[bytes]:
        return [
            self.codec.encode_raw(
                "BATTERY_STATUS",
                id=0,
                battery_function=mav.MAV_BATTERY_FUNCTION_PROPULSION,
                type=mav.MAV_BATTERY_TYPE_UNKNOWN,
                temperature=INT16_UNKNOWN,
                voltages=[UINT16_UNKNOWN] * 10,
                current_battery=-1,
                current_consumed=-1,
                energy_consumed=-1,
                battery_remaining=self._percent(),
                time_remaining=0,
                charge_state=mav.MAV_BATTERY_CHARGE_STATE_OK,
                voltages_ext=[0, 0, 0, 0],
                mode=0,
                fault_bitmask=0,
            )
        ]

    _SIM_ENCODERS: Mapping[int, Callable[[GroundStation, GroundSample], list[bytes]]] = {
        mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _local_position,
        mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: _global_position,
        mav.MAVLINK_MSG_ID_ATTITUDE: _attitude,
        mav.MAVLINK_MSG_ID_VFR_HUD: _vfr_hud,
        mav.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: _thrust,
        mav.MAVLINK_MSG_ID_BATTERY_STATUS: _battery,
    }

    # --- the wall-clock messages --------------------------------------------------------------

    def _heartbeat(self) -> bytes:
        mode = self._mode
        return self.codec.encode_raw(
            "HEARTBEAT",
            type=mav.MAV_TYPE_ROCKET,
            autopilot=mav.MAV_AUTOPILOT_GENERIC,
            base_mode=mode.base_mode,
            custom_mode=mode.custom_mode,
            system_status=mode.value.system_status,
            mavlink_version=3,
        )

    def _sys_status(self) -> bytes:
        return self.codec.encode_raw(
            "SYS_STATUS",
            onboard_control_sensors_present=SENSORS_PRESENT,
            onboard_control_sensors_enabled=SENSORS_PRESENT,
            onboard_control_sensors_health=SENSORS_HEALTH,
            load=0,
            voltage_battery=UINT16_UNKNOWN,
            current_battery=-1,
            battery_remaining=self._percent(),
            drop_rate_comm=0,
            errors_comm=0,
            errors_count1=0,
            errors_count2=0,
            errors_count3=0,
            errors_count4=0,
        )

    def _extended_sys_state(self) -> bytes:
        return self.codec.encode_raw(
            "EXTENDED_SYS_STATE", vtol_state=mav.MAV_VTOL_STATE_UNDEFINED,
            landed_state=self._landed_state,
        )  # fmt: skip

    def _home_position(self) -> bytes:
        """Home is the landing site: the local frame's origin, at the site's coordinates."""
        return self.codec.encode_raw(
            "HOME_POSITION",
            **self._site_fields(),
            x=0.0,
            y=0.0,
            z=0.0,
            q=[1.0, 0.0, 0.0, 0.0],
            approach_x=0.0,
            approach_y=0.0,
            approach_z=0.0,
        )

    def _gps_global_origin(self) -> bytes:
        return self.codec.encode_raw("GPS_GLOBAL_ORIGIN", **self._site_fields())

    def _site_fields(self) -> dict[str, int]:
        """The site as HOME_POSITION and GPS_GLOBAL_ORIGIN carry it: degE7 and mm."""
        site = self.vehicle.site
        return {
            "latitude": round(site.latitude_deg * 1e7),
            "longitude": round(site.longitude_deg * 1e7),
            "altitude": round(site.altitude_m * 1000.0),
        }

    def _wall_message(self, msg_id: int) -> bytes:
        return self._WALL_ENCODERS[msg_id](self)

    _WALL_ENCODERS: Mapping[int, Callable[[GroundStation], bytes]] = {
        mav.MAVLINK_MSG_ID_SYS_STATUS: _sys_status,
        mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: _extended_sys_state,
        mav.MAVLINK_MSG_ID_HOME_POSITION: _home_position,
        mav.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: _gps_global_origin,
    }

    # --- Streams: what the services ask of the station ----------------------------------------

    def set_interval(self, msg_id: int | None, interval_us: int | None) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 off, 0 default, else microseconds (sim time for the
        sim-clock streams)."""
        table, defaults = self._table_of(msg_id)
        if table is None or msg_id is None:
            return RESULT_UNSUPPORTED
        if interval_us is None:
            return RESULT_DENIED
        if interval_us == 0:
            table[msg_id] = defaults[msg_id]
        elif interval_us < 0:
            table[msg_id] = DISABLED
        elif table is self._sim_intervals:
            table[msg_id] = interval_us * 1e-6
            self._next_sim_ms.pop(msg_id, None)
        else:
            table[msg_id] = max(interval_us * 1e-6, MIN_WALL_INTERVAL_S)
        return RESULT_ACCEPTED

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL's value: the interval [us], -1 when off, 0 when not streamed."""
        if msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            return round(HEARTBEAT_S * 1e6)
        table, _ = self._table_of(msg_id)
        if table is None:
            return 0
        interval = table[msg_id]
        if interval < 0.0:
            return -1
        if interval == EVERY_SAMPLE:
            interval = self.vehicle.dt_s
        return round(interval * 1e6)

    def _table_of(self, msg_id: int | None) -> tuple[dict[int, float] | None, Mapping[int, float]]:
        if msg_id in self._sim_intervals:
            return self._sim_intervals, SIM_INTERVALS_S
        if msg_id in self._wall_intervals:
            return self._wall_intervals, WALL_INTERVALS_S
        return None, {}

    def request_message(self, msg_id: int | None, peer: str) -> int:
        """MAV_CMD_REQUEST_MESSAGE: send ``msg_id`` to ``peer`` now."""
        if msg_id == mav.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send(self.services.autopilot_version(), peer, "AUTOPILOT_VERSION")
        elif msg_id == mav.MAVLINK_MSG_ID_PROTOCOL_VERSION:
            self._send(self.services.protocol_version(), peer, "PROTOCOL_VERSION")
        elif msg_id == mav.MAVLINK_MSG_ID_HEARTBEAT:
            self._send(self._heartbeat(), peer, "HEARTBEAT")
        elif msg_id in self._wall_intervals:
            self._send(self._wall_message(msg_id), peer, mav.mavlink_map[msg_id].msgname)
        elif msg_id is not None and msg_id in self._SIM_ENCODERS and self._last is not None:
            for frame in self._SIM_ENCODERS[msg_id](self, self._last):
                self._send(frame, peer, mav.mavlink_map[msg_id].msgname)
        else:
            return RESULT_UNSUPPORTED
        return RESULT_ACCEPTED

    # --- sending ------------------------------------------------------------------------------

    def _destinations(self) -> list[str]:
        peers = [p for p in self._peers if p != self.remote]
        return peers if self.remote is None else [self.remote, *peers]

    def _broadcast(self, frame: bytes, name: str) -> None:
        for peer in self._destinations():
            self._send(frame, peer, name)

    def _send(self, frame: bytes, peer: str, name: str) -> None:
        try:
            self._transport.send(frame, peer)
        except TransportError:
            self.counters.errors["send"] += 1
        else:
            self.counters.sent[name] += 1

    def _expire_peers(self, now: float) -> None:
        while self._peers:
            peer, heard = next(iter(self._peers.items()))
            if now - heard <= self._peer_timeout_s:
                return
            del self._peers[peer]

    def _heard(self, peer: str, now: float) -> None:
        self._peers[peer] = now
        self._peers.move_to_end(peer)
        while len(self._peers) > self._max_peers:
            self._peers.popitem(last=False)

    # --- requests -----------------------------------------------------------------------------

    def _drain(self, now: float) -> None:
        for _ in range(self._max_frames):
            try:
                datagram = self._transport.recv(0.0)
            except TransportTimeout:
                return
            except TransportError:
                self.counters.errors["recv"] += 1
                return
            self._handle(datagram.payload, datagram.peer, now)

    def _handle(self, payload: bytes, peer: str, now: float) -> None:
        try:
            decoded, trusted = self._decode(payload)
        except DecodeError as err:
            self.counters.rejected[err.reason] += 1
            if err.reason in ("mavlink1", "wrong_target"):  # a MAVLink speaker all the same
                self._heard(peer, now)
            return
        self._heard(peer, now)
        name = decoded_name(decoded)
        self.counters.received[name] += 1
        if not trusted:
            self.counters.unsigned[name] += 1
        if name == "HEARTBEAT":
            return  # the peer is learned; nothing to answer
        try:
            label = self.services.answer(decoded, name, peer, trusted)
        except EncodeError:
            self.counters.errors["encode"] += 1
            return
        if label is None:
            self.counters.ignored[name] += 1
        else:
            self.counters.answered[label] += 1

    def _decode(self, frame: bytes) -> tuple[Decoded, bool]:
        """The frame, and whether its sender may change anything: it was correctly signed, or
        no key is configured. Only a frame with no signature at all is retried unkeyed."""
        try:
            return self.codec.decode(frame), True
        except DecodeError as err:
            if self._unkeyed is None or err.reason != "unsigned":
                raise
        return self._unkeyed.decode(frame), False
