"""Real ground stations watch real descents, on loopback: MAVSDK-Python, MAVProxy and a plain
pymavlink ground station, each on its own vehicle's ground link, during one realtime fleet
descent at speed 1 (three ICs, guided by the service over UDP).

The vehicles start first, in standby; the clients connect; then the service starts and the
descents begin. What each client read is compared with the vehicles' own records (their
``.npz`` trajectories and JSON summaries). The clients run as subprocesses (MAVSDK, MAVProxy)
or a thread (pymavlink), each with a timeout, stopped in ``finally``.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from protocol.links import LinkOptions
from protocol.signing import DEFAULT_KEY_ENV, generate_key
from service.launcher import ServiceProcess, free_port
from sim_vehicle.app import FlightSummary, VehicleRunConfig, fly_all
from sim_vehicle.ground_view import FlightMode, pitch_rad, propellant_percent
from sim_vehicle.scenario import load_scenario
from sim_vehicle.site import geodetic_of
from tests.pdg_command import stop_group

pytestmark = [pytest.mark.xdist_group("ground_descent")]

SCENARIO = load_scenario()
IC_MAVSDK, IC_MAVPROXY, IC_PYMAVLINK = 0, 1, 2
CASE = 3  # case 3's ICs differ in vx0 only: the three descents take the same time

MAVSDK_CLIENT = """
import json, math, sys, time
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import Telemetry

port = int(sys.argv[1])
sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
out = {"samples": []}
try:
    sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = sdk.first_autopilot(20.0)
    out["system_id"] = None if system is None else system.get_system_id()
    print("CONNECTED", flush=True)
    if system is not None:
        telemetry, param = Telemetry(system), Param(system)
        t0 = time.monotonic()
        try:
            param.get_param_float("PDG_NO_SUCH")
            out["unknown_param"] = "found"
        except Exception as err:
            out["unknown_param"] = type(err).__name__ + ": " + str(err)
        out["unknown_param_s"] = time.monotonic() - t0
        out["hold_s"] = param.get_param_float("PDG_HOLD_S")
        seen_descent = False
        deadline = time.monotonic() + 120.0
        while time.monotonic() < deadline:
            p, pv = telemetry.position(), telemetry.position_velocity_ned()
            b, a = telemetry.battery(), telemetry.attitude_euler()
            mode, landed = telemetry.flight_mode(), telemetry.landed_state()
            out["samples"].append({
                "mode": mode.name, "landed": landed.name,
                "lat": p.latitude_deg, "lon": p.longitude_deg,
                "alt": p.absolute_altitude_m, "rel_alt": p.relative_altitude_m,
                "ned": [pv.position.north_m, pv.position.east_m, pv.position.down_m],
                "battery": b.remaining_percent, "pitch": a.pitch_deg, "armed": telemetry.armed(),
            })
            seen_descent = seen_descent or landed.name == "LANDING"
            if seen_descent and landed.name == "ON_GROUND":
                break
            time.sleep(0.1)
        h = telemetry.health()
        out["health"] = {k: getattr(h, k) for k in dir(h) if k.startswith("is_")}
        param.destroy()
        telemetry.destroy()
finally:
    sdk.destroy()
print("RESULT " + json.dumps(out), flush=True)
"""


def _free_udp_run(n: int) -> int:
    """A port P such that P..P+n-1 are all free UDP ports on loopback now."""
    for _ in range(100):
        base = free_port(socket.SOCK_DGRAM)
        if base + n > 65535:
            continue
        socks = []
        try:
            for port in range(base, base + n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", port))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        return base
    raise RuntimeError(f"no run of {n} free UDP ports")


@dataclass
class Pymavlink:
    """A plain pymavlink ground station listening on one port, on a thread."""

    port: int
    stop: threading.Event = field(default_factory=threading.Event)
    positions: list[tuple[float, Any]] = field(default_factory=list)
    heartbeats: list[Any] = field(default_factory=list)
    texts: list[Any] = field(default_factory=list)
    error: BaseException | None = None

    def run(self) -> None:
        from pymavlink import mavutil

        try:
            conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.port}", dialect="common")
            try:
                while not self.stop.is_set():
                    msg = conn.recv_match(blocking=True, timeout=0.2)
                    if msg is None:
                        continue
                    kind = msg.get_type()
                    if kind == "LOCAL_POSITION_NED":
                        self.positions.append((time.monotonic(), msg))
                    elif kind == "HEARTBEAT":
                        self.heartbeats.append(msg)
                    elif kind == "STATUSTEXT":
                        self.texts.append(msg)
            finally:
                conn.close()
        except BaseException as err:
            self.error = err


def _lines(stream: Any, out: queue.Queue[str]) -> None:
    for line in stream:
        out.put(line.rstrip("\n"))


@dataclass
class Descent:
    summaries: dict[int, FlightSummary]
    flown: dict[int, dict[str, np.ndarray]]
    mavsdk: dict[str, Any]
    mavproxy: list[str]
    mavproxy_tlog: Path
    pymavlink: Pymavlink


@pytest.fixture(scope="module")
def descent(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Descent]:
    pytest.importorskip("mavsdk")
    pytest.importorskip("MAVProxy")
    tmp = tmp_path_factory.mktemp("ground_descent")
    key = generate_key()
    key_file = tmp / "service.key"
    key_file.write_text(key)
    key_file.chmod(0o600)
    base = _free_udp_run(3)
    service_port = free_port(socket.SOCK_DGRAM)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with contextlib.ExitStack() as stack:
        mavsdk = subprocess.Popen(
            [sys.executable, "-c", MAVSDK_CLIENT, str(base + IC_MAVSDK)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        )  # fmt: skip
        stack.callback(stop_group, mavsdk)
        home = tmp / "mavproxy"
        home.mkdir()
        mavproxy = subprocess.Popen(
            [sys.executable, "-u", "-m", "MAVProxy.mavproxy",
             f"--master=udpin:127.0.0.1:{base + IC_MAVPROXY}", "--non-interactive",
             "--daemon", "--logfile", str(home / "mav.tlog")],
            cwd=home, env={**env, "HOME": str(home)}, stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        )  # fmt: skip
        stack.callback(stop_group, mavproxy)
        proxy_lines: queue.Queue[str] = queue.Queue()
        reader = threading.Thread(target=_lines, args=(mavproxy.stdout, proxy_lines), daemon=True)
        reader.start()
        sdk_lines: queue.Queue[str] = queue.Queue()
        sdk_reader = threading.Thread(target=_lines, args=(mavsdk.stdout, sdk_lines), daemon=True)
        sdk_reader.start()
        gcs = Pymavlink(base + IC_PYMAVLINK)
        listener = threading.Thread(target=gcs.run, daemon=True)
        listener.start()
        stack.callback(listener.join, 10)
        stack.callback(gcs.stop.set)

        os.environ[DEFAULT_KEY_ENV] = key  # the in-process vehicles' key
        stack.callback(os.environ.pop, DEFAULT_KEY_ENV, None)
        config = VehicleRunConfig(
            case_id=CASE,
            ics=(IC_MAVSDK, IC_MAVPROXY, IC_PYMAVLINK),
            mode="realtime",
            start_timeout_s=60.0,
            out_dir=tmp / "out",
            link=LinkOptions(transport="udp", udp_service=("127.0.0.1", service_port)),
            gcs_udp=("127.0.0.1", base),
            gcs_linger_s=3.0,
        )
        stop = threading.Event()
        result: list[list[FlightSummary]] = []
        fleet = threading.Thread(target=lambda: result.append(fly_all(config, stop)), daemon=True)
        fleet.start()
        stack.callback(fleet.join, 30)
        stack.callback(stop.set)
        # In standby until the service is up: every client sees the vehicle first.
        deadline = time.monotonic() + 30.0
        sdk_seen: list[str] = []
        while time.monotonic() < deadline:
            with contextlib.suppress(queue.Empty):
                sdk_seen.append(sdk_lines.get(timeout=0.1))
            if "CONNECTED" in sdk_seen and gcs.heartbeats:
                break
        assert "CONNECTED" in sdk_seen, sdk_seen
        time.sleep(2.0)  # MAVProxy's and MAVSDK's first requests are answered in standby
        service = stack.enter_context(
            ServiceProcess(tmp, service_port, key_file=key_file, transport="udp",
                           env={k: v for k, v in env.items() if k != DEFAULT_KEY_ENV})
        )  # fmt: skip
        service.wait_up()
        fleet.join(timeout=120)
        assert not fleet.is_alive(), "the descents did not end"
        try:
            out, _ = mavsdk.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            stop_group(mavsdk)
            out = ""
        sdk_seen.extend(out.splitlines())
        while not sdk_lines.empty():
            sdk_seen.append(sdk_lines.get())
        results = [line for line in sdk_seen if line.startswith("RESULT ")]
        assert results, "\n".join(sdk_seen)
        stop_group(mavproxy)
        reader.join(timeout=5)
        proxy = []
        while not proxy_lines.empty():
            proxy.append(proxy_lines.get())
        gcs.stop.set()
        listener.join(timeout=10)
        (summaries,) = result
        flown = {}
        for s in summaries:
            with np.load(tmp / "out" / f"{s.vehicle.vehicle}.npz") as data:
                flown[s.vehicle.ic] = {k: data[k] for k in data.files}
        yield Descent(
            {s.vehicle.ic: s for s in summaries},
            flown,
            json.loads(results[-1].removeprefix("RESULT ")),
            proxy,
            home / "mav.tlog",
            gcs,
        )


def _on_trajectory(values: np.ndarray, rows: np.ndarray, tol: float) -> bool:
    """Whether ``values`` equal some row of ``rows`` within ``tol`` (per component)."""
    return bool(np.any(np.all(np.abs(rows - values) <= tol, axis=1)))


@pytest.mark.timeout(300)
def test_every_descent_landed(descent: Descent) -> None:
    for ic, summary in descent.summaries.items():
        assert summary.landed, (ic, summary.as_dict())


@pytest.mark.timeout(300)
def test_mavsdk_reads_position_mode_landed_state_battery_and_attitude(descent: Descent) -> None:
    result = descent.mavsdk
    flown = descent.flown[IC_MAVSDK]
    r_m, mass = flown["r_m"], flown["mass_kg"]
    assert result["system_id"] == 1 + IC_MAVSDK  # VehicleRunConfig.first_system_id + IC
    assert "DOES_NOT_EXIST" in result["unknown_param"].upper().replace(" ", "_") or (
        "NOT_FOUND" in result["unknown_param"].upper()
    ), result["unknown_param"]
    assert result["unknown_param_s"] < 5.0  # answered, not timed out after its retries
    assert result["hold_s"] == pytest.approx(0.5)
    samples = [s for s in result["samples"] if math.isfinite(s["lat"])]
    assert len(samples) > 100, result["samples"][:5]
    site = SCENARIO.site
    track = np.array([[g.latitude_deg, g.altitude_m] for g in
                      (geodetic_of(site, x, z) for x, z in r_m)])  # fmt: skip
    local = np.column_stack([r_m[:, 0], np.zeros(len(r_m)), -r_m[:, 1]])
    dry = SCENARIO.vehicle.wet_mass_kg - SCENARIO.vehicle.propellant_kg
    percents = {propellant_percent(m - dry, SCENARIO.vehicle.propellant_kg) for m in mass}
    force = flown["force_n"]
    box = np.array([SCENARIO.vehicle.fx_max_n, SCENARIO.vehicle.fz_max_n])
    pitches = np.degrees([pitch_rad(*row) for row in np.clip(force, -box, box)] + [0.0])
    for s in samples:
        assert s["lon"] == pytest.approx(site.longitude_deg, abs=1e-7)
        assert _on_trajectory(np.array([s["lat"], s["alt"]]), track, np.array([2e-7, 2e-3])), s
        assert s["rel_alt"] == pytest.approx(s["alt"] - site.altitude_m, abs=2e-3)
        assert _on_trajectory(np.array(s["ned"]), local, 1e-3), s
        assert round(s["battery"]) in percents, s
        assert bool(np.any(np.abs(pitches - s["pitch"]) < 1e-3)), s
    modes = [s["mode"] for s in result["samples"]]
    landed = [s["landed"] for s in result["samples"]]
    summary = descent.summaries[IC_MAVSDK].vehicle
    assert summary.failsafe_samples == {"guided": SCENARIO.mission.steps}  # the records ...
    assert set(modes) <= {"READY", "OFFBOARD"}, modes  # ... and what MAVSDK read
    assert "OFFBOARD" in modes
    known = [state for state in landed if state != "UNKNOWN"]  # none yet: MAVSDK's first
    assert landed[len(landed) - len(known) :] == known  # ... samples, before any arrived
    assert (known[0], modes[0]) == ("IN_AIR", "READY")  # standby before the descent
    assert (known[-1], modes[-1]) == ("ON_GROUND", "READY")  # landed
    assert "LANDING" in known
    assert all(s["armed"] for s in result["samples"] if s["mode"] == "OFFBOARD")
    assert result["health"]["is_global_position_ok"]
    assert result["health"]["is_local_position_ok"]


@pytest.mark.timeout(300)
def test_mavproxy_shows_the_modes_and_the_whole_descent_without_false_alarms(
    descent: Descent,
) -> None:
    from pymavlink import mavutil

    text = "\n".join(descent.mavproxy)
    guided, landed = FlightMode.GUIDED.custom_mode, FlightMode.LANDED.custom_mode
    assert f"Mode({guided})" in text, text  # the documented numbers (docs/ground-stations.md)
    assert f"Mode({landed})" in text, text
    assert "landed: miss" in text, text
    for alarm in ("fence breach", "STATUS", "Flight battery warning"):
        assert alarm not in text, text
    log = mavutil.mavlink_connection(str(descent.mavproxy_tlog), dialect="common")
    stamps = []
    while (msg := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
        assert msg.get_srcSystem() == 1 + IC_MAVPROXY
        stamps.append(msg.time_boot_ms)
    log.close()
    steps = SCENARIO.mission.steps
    dt_ms = round(SCENARIO.mission.dt_s * 1000)
    assert stamps == [k * dt_ms for k in range(steps + 1)]  # the whole descent, every sample


@pytest.mark.timeout(300)
def test_pymavlink_measures_10_hz_and_receives_the_touchdown_state(descent: Descent) -> None:
    gcs = descent.pymavlink
    assert gcs.error is None, gcs.error
    positions = gcs.positions
    steps = SCENARIO.mission.steps
    assert [m.time_boot_ms for _, m in positions] == [100 * k for k in range(steps + 1)]
    span = positions[-1][0] - positions[0][0]
    rate = (len(positions) - 1) / span
    assert rate == pytest.approx(10.0, rel=0.01), rate
    final = positions[-1][1]
    outcome = descent.summaries[IC_PYMAVLINK].vehicle.outcome
    assert outcome is not None
    r_f = descent.flown[IC_PYMAVLINK]["r_m"][-1]
    v_f = descent.flown[IC_PYMAVLINK]["v_m_s"][-1]
    assert (final.x, final.z) == (np.float32(r_f[0]), -np.float32(r_f[1]))
    assert (final.vx, final.vz) == (np.float32(v_f[0]), -np.float32(v_f[1]))
    assert final.vx == pytest.approx(outcome.vx_f_m_s, abs=1e-5)
    assert -final.vz == pytest.approx(outcome.vz_f_m_s, abs=1e-5)
    modes = [FlightMode.STANDBY.custom_mode, FlightMode.GUIDED.custom_mode,
             FlightMode.LANDED.custom_mode]  # fmt: skip
    seen = [hb.custom_mode for hb in gcs.heartbeats]
    assert [m for i, m in enumerate(seen) if i == 0 or seen[i - 1] != m] == modes
    severities = {t.text: t.severity for t in gcs.texts}
    figures = f"miss {outcome.miss_m:.2f} m, speed {outcome.touchdown_speed_m_s:.2f} m/s"
    assert severities[f"landed: {figures}"] == 5  # MAV_SEVERITY_NOTICE
