"""``pdg lab flood``: guidance under a flood of garbage at the service's UDP port.

Two phases, with processes of their own and a key made for the run:

1. Decode capacity: the senders (:mod:`lab.flood_sender`; garbage from many source ports) send
   as fast as they can to an unguarded UDP endpoint in this process, read by the service's own
   link (its codec, with a key): the garbage it decodes and rejects per CPU second with no
   landers (one core's worth, whatever else the machine runs), which is what the service could
   take in if every datagram reached the decoder.
2. The flood: a ``pdg service`` and a ``pdg vehicle`` fleet, both over UDP, the fleet in
   realtime at ``speed``. The senders start with the service and wait; once every lander has a
   session (and so is known to the service), they flood the service's port at ``rate``
   datagrams/s (default ``factor`` times the capacity) until the fleet is down; then the service
   gets SIGTERM, the flood still on.

Reported: the rates the senders measured, the flood's ratio to the capacity, each lander's
control samples GUIDED (a setpoint answering its state), HOLD and FALLBACK
(:mod:`sim_vehicle.failsafe`), the landed count, the service's drops by reason (its stats), the
kernel's drops at its sockets (``/proc/net/udp``: the shared socket's, and the known landers'
own sockets' together), the service's CPU under the flood and its SIGTERM-to-exit time.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, TextIO

from lab.capacity import process_cpu_s
from lab.flood_sender import GO_SIGNAL, REPORT_PREFIX, SENDER_CODE, UP_LINE
from pdg_errors import ConfigError
from protocol.codec import Codec
from protocol.keyfile import write_key
from protocol.link import MavlinkLink
from protocol.links import SERVICE_COMPONENT_ID, SERVICE_SYSTEM_ID
from protocol.signing import Signing, load_key
from protocol.transport import Datagram
from protocol.udp_transport import UdpServiceTransport
from service.launcher import ServiceProcess, free_port, helper_process, wait_for_line
from sim_vehicle.app import vehicle_name
from sim_vehicle.scenario import load_scenario
from sim_vehicle.terminal_output import progress_bar, table_stream, write_json

START_TIMEOUT_S = 30.0
SESSION_OPENED = "session opened"
"""What the service logs when a vehicle's session opens (``service.server``)."""
STOP_TIMEOUT_S = 10.0
"""How long the service may take to exit after SIGTERM before it is killed."""


@dataclass(frozen=True)
class FloodConfig:
    case_id: int = 1
    ics: tuple[int, ...] | None = (0, 5, 10, 15, 19)
    """The landers' initial conditions; None: every one of the case."""
    speed: float = 1.0
    """The fleet's realtime speed factor."""
    rate: float | None = None
    """Datagrams/s of garbage in the flood; None: ``factor`` times the decode capacity."""
    factor: float = 3.0
    senders: int = 2
    """Sender processes, the rate and the sources split between them."""
    sources: int = 256
    """Source ports the garbage comes from, all senders together."""
    capacity_window_s: float = 4.0
    seed: int = 0
    json_path: str | None = None

    def __post_init__(self) -> None:
        if self.ics == ():
            raise ConfigError("ics", "at least one lander is needed")
        for name in ("speed", "factor", "capacity_window_s", "rate"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ConfigError(name, f"must be > 0, got {value}")
        if not 1 <= self.senders <= self.sources:
            raise ConfigError("senders", "need 1 <= senders <= sources")

    def lander_ics(self) -> tuple[int, ...]:
        """The initial conditions flown: ``ics``, or every one of the case."""
        if self.ics is not None:
            return self.ics
        return tuple(range(len(load_scenario().case(self.case_id).initial_states)))


# --- pure parts ---------------------------------------------------------------------------------


def sent_per_s(reports: list[dict[str, Any]]) -> float:
    """The senders' rate together: each one's datagrams over its own sending time, summed."""
    return sum(r["sent"] / r["seconds"] for r in reports if r["seconds"] > 0)


def lander_row(record: dict[str, Any]) -> dict[str, Any]:
    """One lander's figures from its ``<name>.json`` (``pdg vehicle``)."""
    modes = record.get("failsafe_samples", {})
    guided, hold, fallback = (int(modes.get(m, 0)) for m in ("guided", "hold", "fallback"))
    samples = guided + hold + fallback
    return {
        "vehicle": record["vehicle"],
        "ic": record["ic"],
        "landed": bool(record.get("landed")),
        "samples": samples,
        "guided": guided,
        "hold": hold,
        "fallback": fallback,
        "guided_share": guided / samples if samples else 0.0,
        "error": record.get("error"),
    }


def parse_kernel_drops(table: str, port: int) -> dict[str, int]:
    """From ``/proc/net/udp``'s text, the drops of the sockets bound to ``port``: ``shared``
    (unconnected) and ``own`` (connected ones: the known sources' own sockets, summed)."""
    drops = {"shared": 0, "own": 0}
    for line in table.splitlines()[1:]:
        fields = line.split()
        if len(fields) < 13 or int(fields[1].rsplit(":", 1)[1], 16) != port:
            continue
        connected = int(fields[2].rsplit(":", 1)[1], 16) != 0
        drops["own" if connected else "shared"] += int(fields[-1])
    return drops


def kernel_drops(port: int) -> dict[str, int] | None:
    """:func:`parse_kernel_drops` of this machine's IPv4 UDP table; None where it has none."""
    try:
        return parse_kernel_drops(Path("/proc/net/udp").read_text(), port)
    except OSError:
        return None


# --- processes ----------------------------------------------------------------------------------


class CountingEndpoint(UdpServiceTransport):
    """An unguarded service endpoint that counts the datagrams it hands over."""

    datagrams = 0

    def recv_many(self, timeout_s: float, max_n: int) -> list[Datagram]:
        batch = super().recv_many(timeout_s, max_n)
        self.datagrams += len(batch)
        return batch


class Senders:
    """``config.senders`` garbage senders at loopback ``port`` (``rate`` None: full speed),
    started (up, not yet sending) on entering, sending from :meth:`go` and stopped on leaving;
    :attr:`reports` then holds what each sent."""

    def __init__(self, config: FloodConfig, port: int, rate: float | None, workdir: Path) -> None:
        self._config, self._port, self._rate, self._workdir = config, port, rate, workdir
        self._stack = contextlib.ExitStack()
        self._logs: list[Path] = []
        self._processes: list[subprocess.Popen[bytes]] = []
        self.reports: list[dict[str, Any]] = []

    def go(self) -> None:
        for process in self._processes:
            process.send_signal(GO_SIGNAL)

    def __enter__(self) -> Senders:
        n = self._config.senders
        with self._stack as stack:
            for k in range(n):
                log = self._workdir / f"sender-{self._port}-{k}.log"
                arguments = {
                    "port": self._port,
                    "rate": None if self._rate is None else self._rate / n,
                    "sources": self._config.sources // n,
                    "seed": self._config.seed * 1000 + k,
                }
                command = [sys.executable, "-c", SENDER_CODE, json.dumps(arguments)]
                process = stack.enter_context(helper_process(command, log))
                wait_for_line(process, log, UP_LINE, START_TIMEOUT_S, "flood sender")
                self._logs.append(log)
                self._processes.append(process)
            self._stack = stack.pop_all()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stack.close()
        for log in self._logs:
            for line in log.read_text().splitlines():
                if line.startswith(REPORT_PREFIX):
                    self.reports.append(json.loads(line[len(REPORT_PREFIX) :]))


def measure_decode_capacity(config: FloodConfig, key: bytes, workdir: Path) -> dict[str, Any]:
    """Phase 1 (module docstring): datagrams decoded and rejected per CPU second of the decoder
    (``decoded_per_cpu_s``: the capacity of one core, which the machine's other load does not
    change) and per wall second (``decoded_per_s``: what it got through on this machine
    meanwhile), and the senders' rate."""
    codec = Codec(SERVICE_SYSTEM_ID, SERVICE_COMPONENT_ID, Signing(key, 0))
    with CountingEndpoint(("127.0.0.1", 0)) as endpoint:
        link = MavlinkLink(endpoint, codec)
        with Senders(config, endpoint.local_address[1], None, workdir) as senders:
            senders.go()
            while not endpoint.datagrams:
                link.recv_many(0.05)
            start, cpu, counted = time.monotonic(), time.process_time(), endpoint.datagrams
            while time.monotonic() - start < config.capacity_window_s:
                link.recv_many(0.05)
            elapsed, cpu = time.monotonic() - start, time.process_time() - cpu
            decoded = endpoint.datagrams - counted
    return {
        "decoded_per_cpu_s": decoded / cpu,
        "decoded_per_s": decoded / elapsed,
        "decoder_cpu": cpu / elapsed,
        "sent_per_s": sent_per_s(senders.reports),
        "rejections": dict(link.rejections),
    }


def _vehicle_command(config: FloodConfig, port: int, key_file: Path, out_dir: Path) -> list[str]:
    return [
        sys.executable,
        "-m",
        "pdg.cli",
        "vehicle",
        "--transport",
        "udp",
        "--udp-service",
        f"127.0.0.1:{port}",
        "--key-file",
        str(key_file),
        "--mode",
        "realtime",
        "--speed",
        str(config.speed),
        "--case",
        str(config.case_id),
        "--ics",
        ",".join(str(ic) for ic in config.lander_ics()),
        "--seed",
        str(config.seed),
        "--out",
        str(out_dir),
    ]


def _wait_sessions(service: ServiceProcess, fleet: subprocess.Popen[bytes], n: int) -> None:
    """Return once the service has opened ``n`` sessions; raise if either process died first
    or it takes longer than :data:`START_TIMEOUT_S`."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while service.log_path.read_text().count(SESSION_OPENED) < n:
        if service.process.poll() is not None or fleet.poll() is not None:
            raise RuntimeError("the service or the fleet ended before every lander had a session")
        if time.monotonic() > deadline:
            raise RuntimeError(f"fewer than {n} sessions opened:\n" + service.log_path.read_text())
        time.sleep(0.05)


def fly_under_flood(
    config: FloodConfig,
    rate: float | None,
    key_file: Path,
    workdir: Path,
    out: TextIO | None = None,
) -> dict[str, Any]:
    """Phase 2 (module docstring), the flood at ``rate`` (None: as fast as the senders can):
    the landers' rows, the service's counters, the kernel's drops and the SIGTERM-to-exit
    time. A progress bar of the flight's wall seconds goes to ``out``."""
    port = free_port(socket.SOCK_DGRAM)
    out_dir = workdir / "fleet"
    flight_s = load_scenario().mission.tf_s / config.speed
    command = _vehicle_command(config, port, key_file, out_dir)
    with (
        ServiceProcess(workdir, port, key_file=key_file, transport="udp") as service,
        Senders(config, port, rate, workdir) as senders,
    ):
        service.wait_up(START_TIMEOUT_S)
        with helper_process(command, workdir / "fleet.log") as fleet:
            _wait_sessions(service, fleet, len(config.lander_ics()))
            senders.go()
            start, cpu = time.monotonic(), process_cpu_s(service.process.pid)
            with progress_bar(out, round(flight_s), "flight under flood", "s") as bar:
                while fleet.poll() is None:
                    with contextlib.suppress(subprocess.TimeoutExpired):
                        fleet.wait(timeout=1.0)
                    if bar.n < bar.total:
                        bar.update(1)
            service_cpu = (process_cpu_s(service.process.pid) - cpu) / (time.monotonic() - start)
            drops = kernel_drops(port)
            service_rc, exit_s = service.stop(STOP_TIMEOUT_S)
        fleet_rc = fleet.returncode
    stats = service.stats()
    records = [
        json.loads((out_dir / f"{vehicle_name('lander', config.case_id, ic)}.json").read_text())
        for ic in config.lander_ics()
    ]
    return {
        "rate_target_per_s": rate,
        "sent_per_s": sent_per_s(senders.reports),
        "senders": senders.reports,
        "landers": [lander_row(r) for r in records],
        "fleet_rc": fleet_rc,
        "service_rc": service_rc,
        "sigterm_exit_s": exit_s,
        "service_cpu": service_cpu,
        "intake_drops": stats.get("intake_drops"),
        "decode_rejections": stats.get("decode_rejections"),
        "setpoints": stats.get("setpoints"),
        "superseded": stats.get("superseded"),
        "state_rejections": stats.get("rejections"),
        "service_errors": stats.get("errors"),
        "kernel_drops": drops,
    }


def measure_flood(config: FloodConfig, out: TextIO | None = None) -> dict[str, Any]:
    """Both phases (module docstring), with a fresh key in a folder of their own; the
    machine's load average (1 min) before and after, to read the figures by."""
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="pdg-flood-") as tmp:
        workdir = Path(tmp)
        key_file = workdir / "mavlink.key"
        write_key(key_file)
        capacity = measure_decode_capacity(config, load_key(key_file), workdir)
        per_core = capacity["decoded_per_cpu_s"]
        rate = config.rate if config.rate is not None else config.factor * per_core
        flood = fly_under_flood(config, rate, key_file, workdir, out)
    landers = flood["landers"]
    return {
        "capacity": capacity,
        "flood": flood,
        "ratio_to_capacity": flood["sent_per_s"] / capacity["decoded_per_cpu_s"],
        "landed": sum(r["landed"] for r in landers),
        "min_guided_share": min(r["guided_share"] for r in landers),
        "config": asdict(config),
        "cpu_count": os.cpu_count(),
        "load_average": [load_before, os.getloadavg()[0]],
    }


def format_report(result: dict[str, Any]) -> list[str]:
    """The terminal's lines: the two rates, a row per lander, the service's figures."""
    capacity, flood, config = result["capacity"], result["flood"], result["config"]
    lines = [
        f"decode capacity: {capacity['decoded_per_cpu_s']:,.0f} datagrams decoded and rejected "
        f"per CPU second ({capacity['decoded_per_s']:,.0f}/s on this machine meanwhile, "
        f"{capacity['decoder_cpu']:.0%} of a core)",
        f"flood: {flood['sent_per_s']:,.0f} datagrams/s sent "
        f"({result['ratio_to_capacity']:.1f} x capacity) from {config['sources']} source ports, "
        f"{config['senders']} senders; landers in realtime at speed {config['speed']:g}; "
        f"load average {result['load_average'][0]:.1f} before, {result['load_average'][1]:.1f} "
        f"after ({result['cpu_count']} CPUs)",
        f"{'lander':<16} {'landed':>6} {'samples':>7} {'guided':>7} {'hold':>5} {'fallback':>8}"
        f" {'guided %':>8}",
    ]
    for r in flood["landers"]:
        lines.append(
            f"{r['vehicle']:<16} {'yes' if r['landed'] else 'no':>6} {r['samples']:>7} "
            f"{r['guided']:>7} {r['hold']:>5} {r['fallback']:>8} {r['guided_share']:>8.1%}"
        )
    kernel = flood["kernel_drops"]
    dropped = "n/a" if kernel is None else f"shared socket {kernel['shared']}"
    if kernel is not None:
        dropped += f", the landers' own sockets {kernel['own']}"
    lines += [
        f"landed {result['landed']} of {len(flood['landers'])}; service: SIGTERM to exit "
        f"{flood['sigterm_exit_s']:.2f} s (exit status {flood['service_rc']}), "
        f"{flood['setpoints']} setpoints, {flood['service_cpu']:.0%} of a core under the flood",
        f"dropped before decoding: {flood['intake_drops']}; decoded and rejected: "
        f"{flood['decode_rejections']}",
        f"kernel drops (receive buffer full): {dropped}",
    ]
    return lines


def run(config: FloodConfig) -> int:
    """``pdg lab flood``: exit 0 when every lander landed and the service exited on SIGTERM."""
    out = table_stream(config.json_path)
    result = measure_flood(config, out)
    for line in format_report(result):
        print(line, file=out)
    write_json(result, config.json_path)
    landed_all = result["landed"] == len(config.lander_ics())
    return 0 if landed_all and result["flood"]["service_rc"] == 0 else 1
