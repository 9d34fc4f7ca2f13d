"""The link fault model injects what it is configured to, counts it, and replays by seed."""

from __future__ import annotations

import itertools
import math
import threading
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pdg_errors import ConfigError
from protocol.codec import Codec
from protocol.errors import DecodeError, TransportClosed, TransportTimeout
from protocol.faults import (
    FAULT_KINDS,
    FaultyTransport,
    GilbertElliott,
    LinkFaults,
    link_faults_from_document,
    load_link_faults,
)
from protocol.link import MavlinkLink
from protocol.links import LinkOptions, link_fault_summary, with_link_faults
from protocol.messages import VehicleState
from protocol.transport import MemoryBus, MemoryTransport
from service.config import ServiceConfig
from service.server import GuidanceServer
from sim_vehicle.closed_loop import ic_rng
from sim_vehicle.runtime import VehicleConfig, VehicleRuntime
from sim_vehicle.scenario import load_scenario

pytestmark = pytest.mark.timeout(30)

FAST = settings(max_examples=15, deadline=None)


class FakeClock:
    def __init__(self, t_s: float = 0.0) -> None:
        self.t_s = t_s

    def __call__(self) -> float:
        return self.t_s


def frame(i: int) -> bytes:
    return i.to_bytes(4, "big")


def index(payload: bytes) -> int:
    return int.from_bytes(payload, "big")


def drain(endpoint: MemoryTransport | FaultyTransport) -> list[bytes]:
    """Everything the endpoint has ready now."""
    out = []
    while True:
        try:
            out.append(endpoint.recv(0.0).payload)
        except TransportTimeout:
            return out


def through_send(
    faults: LinkFaults, payloads: list[bytes], seed: int = 0, clock: Any = None, step_s: float = 0.0
) -> tuple[list[bytes], FaultyTransport]:
    """Send every payload from a faulty vehicle endpoint; what the service got, in order."""
    bus = MemoryBus()
    clock = clock or FakeClock()
    service = bus.endpoint(MemoryBus.SERVICE)
    vehicle = FaultyTransport(bus.endpoint("v"), faults, None, np.random.default_rng(seed), clock)
    got: list[bytes] = []
    t0_s = clock.t_s
    for i, p in enumerate(payloads):
        if step_s:
            clock.t_s = round(t0_s + i * step_s, 9)  # frame i goes at i * step_s exactly
        vehicle.send(p)
        if i % 1000 == 999:  # the bus inbox holds 4096 frames
            got += drain(service)
    clock.t_s += 10.0  # release anything still delayed or held back
    with pytest.raises(TransportTimeout):
        vehicle.recv(0.0)
    return got + drain(service), vehicle


def through_recv(
    faults: LinkFaults, payloads: list[bytes], seed: int = 0
) -> tuple[list[bytes], FaultyTransport]:
    """Send every payload plainly; what a faulty service endpoint received, in order."""
    bus = MemoryBus()
    clock = FakeClock()
    service = FaultyTransport(
        bus.endpoint(MemoryBus.SERVICE), None, faults, np.random.default_rng(seed), clock
    )
    vehicle = bus.endpoint("v")
    got: list[bytes] = []
    for i, p in enumerate(payloads):
        vehicle.send(p)
        if i % 1000 == 999:
            got += drain(service)
    clock.t_s += 10.0
    return got + drain(service), service


def loss_runs(received: list[bytes], n: int) -> list[int]:
    """Lengths of the runs of consecutive lost frames."""
    seen = np.zeros(n, dtype=bool)
    seen[[index(p) for p in received]] = True
    runs, run = [], 0
    for ok in seen:
        if ok:
            if run:
                runs.append(run)
            run = 0
        else:
            run += 1
    return [*runs, run] if run else runs


def within_6_sigma(count: int, n: int, p: float) -> bool:
    return abs(count - n * p) <= 6.0 * math.sqrt(n * p * (1.0 - p)) + 1.0


# --- loss -------------------------------------------------------------------------------------


@FAST
@given(p=st.floats(0.0, 1.0), seed=st.integers(0, 2**32 - 1))
def test_bernoulli_loss_rate_on_send(p: float, seed: int) -> None:
    n = 2000
    got, t = through_send(LinkFaults(bernoulli_loss=p), [frame(i) for i in range(n)], seed)
    lost = n - len(got)
    assert within_6_sigma(lost, n, p)
    assert [index(g) for g in got] == sorted(index(g) for g in got)  # loss alone keeps order
    c = t.counters.as_dict()["send"]
    assert c["lost_bernoulli"] == lost
    assert c["frames"] == n
    assert c["delivered"] == len(got)
    assert t.counters.as_dict()["recv"]["lost_bernoulli"] == 0


@FAST
@given(p=st.floats(0.0, 1.0), seed=st.integers(0, 2**32 - 1))
def test_bernoulli_loss_rate_on_recv(p: float, seed: int) -> None:
    n = 2000
    got, t = through_recv(LinkFaults(bernoulli_loss=p), [frame(i) for i in range(n)], seed)
    assert within_6_sigma(n - len(got), n, p)
    assert t.counters.recv["lost_bernoulli"] == n - len(got)
    assert t.counters.send["frames"] == 0


def test_gilbert_elliott_loses_in_bursts() -> None:
    n, ge = 20_000, GilbertElliott(p_good_to_bad=0.05, p_bad_to_good=0.25)
    got, t = through_send(LinkFaults(gilbert_elliott=ge), [frame(i) for i in range(n)], seed=3)
    runs = loss_runs(got, n)
    # Bad-state runs are geometric, mean 1 / 0.25 = 4 (std 3.5); ~800 bursts make the sample
    # mean's sigma ~0.12, so +-0.8 is more than 6 sigma.
    assert 3.2 < np.mean(runs) < 4.8
    assert within_6_sigma(n - len(got), n, ge.stationary_loss * 1.0) or (
        abs((n - len(got)) / n - ge.stationary_loss) < 0.05  # bursts correlate: looser
    )
    assert t.counters.send["lost_burst"] == n - len(got) == sum(runs)
    # Bernoulli loss at the same rate has runs of mean 1 / (1 - p) ~ 1.2.
    got_b, _ = through_send(
        LinkFaults(bernoulli_loss=ge.stationary_loss), [frame(i) for i in range(n)], seed=3
    )
    assert np.mean(loss_runs(got_b, n)) < 1.5


def test_gilbert_elliott_loss_inside_states() -> None:
    ge = GilbertElliott(0.1, 0.1, loss_in_bad=0.5, loss_in_good=0.1)
    assert ge.stationary_loss == pytest.approx(0.3)
    n = 4000
    got, _ = through_send(LinkFaults(gilbert_elliott=ge), [frame(i) for i in range(n)], seed=1)
    assert abs((n - len(got)) / n - 0.3) < 0.08


def test_outages_drop_everything_inside_and_nothing_outside() -> None:
    faults = LinkFaults(outages=((2.0, 3.0), (5.5, 6.0)))
    n, step = 1000, 0.01
    got, t = through_send(faults, [frame(i) for i in range(n)], step_s=step)
    sent_at = {i: round(i * step, 9) for i in range(n)}
    expected = [i for i in range(n) if not faults.in_outage(sent_at[i])]
    assert [index(g) for g in got] == expected
    assert len(expected) == n - 150
    assert t.counters.send["lost_outage"] == 150


def test_outages_on_their_own_clock_which_may_read_none() -> None:
    """The vehicle places outages on its descent clock: nothing is lost before the descent
    starts (the clock reads None), and the windows follow that clock, not the transport's."""
    bus = MemoryBus()
    service = bus.endpoint(MemoryBus.SERVICE)
    faults = LinkFaults(outages=((1.0, 2.0),))
    vehicle = FaultyTransport(bus.endpoint("v"), faults, None, np.random.default_rng(0))
    descent: list[float | None] = [None]
    vehicle.set_outage_clock(lambda: descent[0])
    for i, t in enumerate([None, None, 0.5, 1.0, 1.5, 1.99, 2.0, 3.0]):
        descent[0] = t
        vehicle.send(frame(i))
    assert [index(g) for g in drain(service)] == [0, 1, 2, 6, 7]
    assert vehicle.counters.send["lost_outage"] == 3


# --- delay, reordering, duplication -----------------------------------------------------------


@FAST
@given(delay_s=st.floats(0.0, 0.5), jitter_s=st.floats(0.0, 0.5), seed=st.integers(0, 1000))
def test_delay_and_jitter_on_recv_with_a_fake_clock(
    delay_s: float, jitter_s: float, seed: int
) -> None:
    bus, clock = MemoryBus(), FakeClock()
    faults = LinkFaults(delay_s=delay_s, jitter_s=jitter_s)
    service = FaultyTransport(
        bus.endpoint(MemoryBus.SERVICE), None, faults, np.random.default_rng(seed), clock
    )
    vehicle, n, tick = bus.endpoint("v"), 20, 0.001
    for i in range(n):
        vehicle.send(frame(i))
    first_seen: dict[int, float] = {}
    while len(first_seen) < n and clock.t_s < 2.0:
        for p in drain(service):
            first_seen[index(p)] = clock.t_s
        clock.t_s = round(clock.t_s + tick, 9)
    assert sorted(first_seen) == list(range(n))
    lo, hi = max(delay_s - jitter_s, 0.0), delay_s + jitter_s
    for t_s in first_seen.values():
        assert lo - tick <= t_s <= hi + tick
    assert service.counters.recv["delayed"] == sum(1 for t in first_seen.values() if t > 0)


def test_delayed_sends_go_out_on_recv_calls() -> None:
    bus, clock = MemoryBus(), FakeClock()
    service = bus.endpoint(MemoryBus.SERVICE)
    vehicle = FaultyTransport(
        bus.endpoint("v"), LinkFaults(delay_s=0.1), None, np.random.default_rng(0), clock
    )
    vehicle.send(b"late")
    assert drain(service) == []
    clock.t_s = 0.099
    with pytest.raises(TransportTimeout):
        vehicle.recv(0.0)
    assert drain(service) == []
    clock.t_s = 0.1
    with pytest.raises(TransportTimeout):
        vehicle.recv(0.0)
    assert drain(service) == [b"late"]
    assert vehicle.counters.send["delayed"] == 1


def test_recv_waits_for_a_delayed_frame_in_real_time() -> None:
    bus = MemoryBus()
    with FaultyTransport(
        bus.endpoint(MemoryBus.SERVICE), None, LinkFaults(delay_s=0.05), np.random.default_rng(0)
    ) as service:
        bus.endpoint("v").send(b"x")
        datagram = service.recv(5.0)  # returns when due, well before the timeout
        assert datagram == type(datagram)("v", b"x")
        with pytest.raises(TransportTimeout):
            service.recv(0.01)


def test_reordering_swaps_with_the_next_frame() -> None:
    got, t = through_send(LinkFaults(reorder_probability=1.0), [frame(i) for i in range(6)])
    assert [index(g) for g in got] == [1, 0, 3, 2, 5, 4]
    assert t.counters.send["reordered"] == 3


@FAST
@given(p=st.floats(0.05, 0.9), seed=st.integers(0, 1000))
def test_reordering_is_adjacent_swaps(p: float, seed: int) -> None:
    n = 300
    got, t = through_send(LinkFaults(reorder_probability=p), [frame(i) for i in range(n)], seed)
    order = [index(g) for g in got]
    assert sorted(order) == list(range(n))
    swaps = sum(1 for a, b in itertools.pairwise(order) if a > b)
    # the last frame, if held back, has no successor to swap with: it goes after its hold time
    assert swaps in (t.counters.send["reordered"], t.counters.send["reordered"] - 1)
    assert all(abs(k - i) <= 1 for k, i in enumerate(order))


def test_a_held_frame_goes_after_its_hold_time_if_nothing_follows() -> None:
    bus, clock = MemoryBus(), FakeClock()
    service = bus.endpoint(MemoryBus.SERVICE)
    faults = LinkFaults(reorder_probability=1.0, reorder_max_hold_s=0.2)
    vehicle = FaultyTransport(bus.endpoint("v"), faults, None, np.random.default_rng(0), clock)
    vehicle.send(b"alone")
    clock.t_s = 0.19
    with pytest.raises(TransportTimeout):
        vehicle.recv(0.0)
    assert drain(service) == []
    clock.t_s = 0.2
    with pytest.raises(TransportTimeout):
        vehicle.recv(0.0)
    assert drain(service) == [b"alone"]


@FAST
@given(p=st.floats(0.0, 1.0), seed=st.integers(0, 1000))
def test_duplication_duplicates(p: float, seed: int) -> None:
    n = 500
    got, t = through_recv(LinkFaults(duplicate_probability=p), [frame(i) for i in range(n)], seed)
    counts = Counter(index(g) for g in got)
    assert set(counts) == set(range(n))
    assert set(counts.values()) <= {1, 2}
    duplicated = sum(1 for c in counts.values() if c == 2)
    assert duplicated == t.counters.recv["duplicated"]
    assert within_6_sigma(duplicated, n, p)
    assert t.counters.recv["delivered"] == n + duplicated


# --- corruption -------------------------------------------------------------------------------


def test_corruption_changes_bytes_and_the_codec_rejects_it() -> None:
    vehicle_codec, guidance_codec = Codec(1, 1), Codec(250, 191)
    originals = []
    for k in range(500):
        state = VehicleState(
            0.1 * k, np.array([-10.0 + k, 1500.0]), np.array([1.0, -40.0]), 1800.0, 300.0
        )
        originals += vehicle_codec.encode(state)
    faults = LinkFaults(corrupt_probability=1.0, corrupt_max_bit_flips=4)
    got, t = through_send(faults, originals, seed=5)
    assert len(got) == len(originals)
    assert all(g != o and len(g) == len(o) for g, o in zip(got, originals, strict=True))
    assert t.counters.send["corrupted"] == len(originals)
    reasons: Counter[str] = Counter()
    for g in got:
        try:
            guidance_codec.decode(g)
            reasons["accepted"] += 1
        except DecodeError as err:
            reasons[err.reason] += 1
    # The CRC catches flips in the payload; flips in the header are refused earlier (length,
    # flags, message id, magic). Either way the frame never reaches the guidance.
    assert reasons["accepted"] <= 0.01 * len(got)
    assert reasons.most_common(1)[0][0] == "bad_crc"
    assert reasons["bad_crc"] >= 0.4 * len(got)


def test_single_bit_flips_touch_one_bit() -> None:
    got, _ = through_send(
        LinkFaults(corrupt_probability=1.0, corrupt_max_bit_flips=1), [bytes(8)] * 50
    )
    assert all(sum(bin(b).count("1") for b in g) == 1 for g in got)


# --- determinism and counters -----------------------------------------------------------------

EVERYTHING = LinkFaults(
    bernoulli_loss=0.05,
    gilbert_elliott=GilbertElliott(0.02, 0.3),
    delay_s=0.02,
    jitter_s=0.01,
    reorder_probability=0.1,
    duplicate_probability=0.1,
    corrupt_probability=0.1,
    outages=((1.0, 1.5),),
)


@FAST
@given(seed=st.integers(0, 2**63))
def test_same_seed_same_faults(seed: int) -> None:
    payloads = [frame(i) for i in range(400)]
    a, ta = through_send(EVERYTHING, payloads, seed, step_s=0.01)
    b, tb = through_send(EVERYTHING, payloads, seed, step_s=0.01)
    assert a == b
    assert ta.counters.as_dict() == tb.counters.as_dict()
    c, _ = through_send(EVERYTHING, payloads, seed + 1, step_s=0.01)
    assert c != a


def test_counters_add_up() -> None:
    n = 3000
    got, t = through_send(EVERYTHING, [frame(i) for i in range(n)], seed=11, step_s=0.001)
    c = t.counters.as_dict()["send"]
    assert set(c) == {"frames", "delivered", *FAULT_KINDS}
    assert all(c[k] > 0 for k in FAULT_KINDS)
    lost = c["lost_outage"] + c["lost_burst"] + c["lost_bernoulli"]
    assert c["frames"] == n
    assert c["delivered"] == len(got) == n - lost + c["duplicated"]
    assert c["lost_outage"] == 500  # 1.0 <= 0.001 k < 1.5


def test_passthrough_and_close() -> None:
    bus = MemoryBus()
    inner = bus.endpoint("v")
    with FaultyTransport(inner, None, None, np.random.default_rng(0)) as t:
        t.send(b"a")
        assert bus.endpoint(MemoryBus.SERVICE).recv(1.0).payload == b"a"
        bus.endpoint(MemoryBus.SERVICE).send(b"b", "v")
        assert t.recv(1.0).payload == b"b"
        assert t.counters.as_dict()["send"]["delivered"] == 1
    with pytest.raises(TransportClosed):
        inner.send(b"c")
    with pytest.raises(TransportClosed):
        t.recv(0.0)


def test_symmetric_and_is_active() -> None:
    f = LinkFaults.symmetric(loss=0.1, delay_s=0.05, jitter_s=0.01)
    assert (f.bernoulli_loss, f.delay_s, f.jitter_s) == (0.1, 0.05, 0.01)
    assert f.is_active
    assert not LinkFaults().is_active
    assert not LinkFaults(reorder_max_hold_s=1.0).is_active


# --- configuration ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"bernoulli_loss": 1.5}, "bernoulli_loss"),
        ({"bernoulli_loss": -0.1}, "bernoulli_loss"),
        ({"bernoulli_loss": math.nan}, "bernoulli_loss"),
        ({"reorder_probability": True}, "reorder_probability"),
        ({"duplicate_probability": "0.1"}, "duplicate_probability"),
        ({"corrupt_probability": 2}, "corrupt_probability"),
        ({"delay_s": -1.0}, "delay_s"),
        ({"jitter_s": math.inf}, "jitter_s"),
        ({"reorder_max_hold_s": -0.1}, "reorder_max_hold_s"),
        ({"corrupt_max_bit_flips": 0}, "corrupt_max_bit_flips"),
        ({"corrupt_max_bit_flips": 1.5}, "corrupt_max_bit_flips"),
        ({"outages": ((2.0, 1.0),)}, "outages[0]"),
        ({"outages": ((0.0, 1.0), (3.0,))}, "outages[1]"),
        ({"outages": ((0.0, math.nan),)}, "outages[0]"),
        ({"outages": (5,)}, "outages[0]"),
        ({"gilbert_elliott": {"p_good_to_bad": 0.1}}, "gilbert_elliott"),
    ],
)
def test_invalid_faults_name_the_field(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        LinkFaults(**kwargs)
    assert info.value.field == field


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"p_good_to_bad": 1.1, "p_bad_to_good": 0.5}, "p_good_to_bad"),
        ({"p_good_to_bad": 0.1, "p_bad_to_good": 0.0}, "p_bad_to_good"),
        ({"p_good_to_bad": 0.1, "p_bad_to_good": 0.5, "loss_in_bad": -1}, "loss_in_bad"),
    ],
)
def test_invalid_gilbert_elliott_names_the_field(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        GilbertElliott(**kwargs)
    assert info.value.field == field


def test_from_mapping_builds_every_field() -> None:
    f = LinkFaults.from_mapping(
        {
            "bernoulli_loss": 0.1,
            "gilbert_elliott": {"p_good_to_bad": 0.01, "p_bad_to_good": 0.3},
            "delay_s": 0.05,
            "jitter_s": 0.01,
            "reorder_probability": 0.02,
            "duplicate_probability": 0.03,
            "corrupt_probability": 0.04,
            "corrupt_max_bit_flips": 2,
            "outages": [[10, 12], [20.5, 21]],
        },
        "faults.uplink",
    )
    assert f.gilbert_elliott == GilbertElliott(0.01, 0.3)
    assert f.outages == ((10.0, 12.0), (20.5, 21.0))
    assert f.corrupt_max_bit_flips == 2


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ({"bernoulli_loss": 2.0}, "faults.uplink.bernoulli_loss"),
        ({"loss": 0.1}, "faults.uplink.loss"),
        ({"outages": [[3, 1]]}, "faults.uplink.outages[0]"),
        ({"outages": 5}, "faults.uplink.outages"),
        (
            {"gilbert_elliott": {"p_good_to_bad": 0.1}},
            "faults.uplink.gilbert_elliott.p_bad_to_good",
        ),
        (
            {"gilbert_elliott": {"p_good_to_bad": 0.1, "p_bad_to_good": 0.5, "x": 1}},
            "faults.uplink.gilbert_elliott.x",
        ),
        (
            {"gilbert_elliott": {"p_good_to_bad": 0.1, "p_bad_to_good": 7}},
            "faults.uplink.gilbert_elliott.p_bad_to_good",
        ),
        ({"gilbert_elliott": 0.5}, "faults.uplink.gilbert_elliott"),
    ],
)
def test_from_mapping_errors_name_the_path(table: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        LinkFaults.from_mapping(table, "faults.uplink", source="f.toml")
    assert info.value.field == field
    assert str(info.value).startswith(f"f.toml: {field}: ")


def test_load_link_faults(tmp_path: Path) -> None:
    path = tmp_path / "faults.toml"
    path.write_text(
        "[faults.uplink]\nbernoulli_loss = 0.2\n\n"
        "[faults.downlink]\ndelay_s = 0.1\njitter_s = 0.02\n"
        "gilbert_elliott = { p_good_to_bad = 0.01, p_bad_to_good = 0.25 }\n"
    )
    up, down = load_link_faults(path)
    assert up == LinkFaults(bernoulli_loss=0.2)
    assert down == LinkFaults(
        delay_s=0.1, jitter_s=0.02, gilbert_elliott=GilbertElliott(0.01, 0.25)
    )
    assert link_faults_from_document({}) == (None, None)
    assert link_faults_from_document({"faults": {"uplink": {}}}) == (LinkFaults(), None)
    with pytest.raises(ConfigError, match=r"faults\.sideways"):
        link_faults_from_document({"faults": {"sideways": {}}})
    path.write_text("[faults.uplink]\ndelay_s = -1\n")
    with pytest.raises(ConfigError) as info:
        load_link_faults(path)
    assert (info.value.field, info.value.source) == ("faults.uplink.delay_s", str(path))
    path.write_text("[faults.uplink\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_link_faults(path)


# --- wired: a vehicle flies through a faulty link to the real service, all in memory ---------


def test_a_vehicle_lands_through_a_faulty_memory_link() -> None:
    scenario, bus, stop = load_scenario(), MemoryBus(), threading.Event()
    server = GuidanceServer(
        ServiceConfig(default_law="zemzev"), MavlinkLink(bus.endpoint(bus.SERVICE), Codec(250, 191))
    )
    serving = threading.Thread(target=server.serve, args=(stop,), daemon=True)
    serving.start()
    options = LinkOptions(
        uplink_faults=LinkFaults.symmetric(loss=0.02, delay_s=0.001, jitter_s=0.0005),
        downlink_faults=LinkFaults(
            bernoulli_loss=0.02, duplicate_probability=0.05, corrupt_probability=0.02
        ),
    )
    name = "lander-c1-00"
    try:
        with with_link_faults(
            options, bus.endpoint(name), np.random.default_rng([0, 1, 0, 7])
        ) as transport:
            config = VehicleConfig(name=name, lockstep_timeout_s=0.02, start_timeout_s=5.0)
            runtime = VehicleRuntime(
                config,
                scenario,
                scenario.case(1).initial_states[0],
                MavlinkLink(transport, Codec(1, 1)),
                ic_rng(0, 1, 0),
            )
            summary = runtime.run()
    finally:
        stop.set()
        serving.join(5.0)
    assert summary.error is None
    assert summary.landed
    faults = link_fault_summary(transport)
    assert faults is not None
    down, up = faults["downlink"], faults["uplink"]
    assert down["lost_bernoulli"] > 0
    assert up["lost_bernoulli"] > 0
    assert down["duplicated"] > 0
    # every uplink frame is delayed; one still in its 1-1.5 ms delay when the run ends (the
    # wall clock: more of them on a loaded machine) is delayed but not delivered
    assert up["delayed"] >= up["delivered"] > 0
    assert up["delayed"] - up["delivered"] <= 5
    assert down["corrupted"] > 0
    assert sum(server.link.rejections.values()) > 0  # corrupted frames the service refused
    assert link_fault_summary(bus.endpoint("plain")) is None


@pytest.mark.timeout(10)
def test_a_faulty_transport_passes_on_why_its_inner_one_hears_nothing() -> None:
    """A vehicle with injected faults still says why nothing came (its zenoh session connected
    to nothing), and says nothing where its transport cannot tell (in memory)."""
    bus = MemoryBus()
    inner = bus.endpoint("a")
    faulty = FaultyTransport(inner, None, LinkFaults(bernoulli_loss=0.5), np.random.default_rng(0))
    assert faulty.connection_problem() is None
    inner.connection_problem = lambda: "connected to nothing"  # type: ignore[attr-defined]
    assert faulty.connection_problem() == "connected to nothing"
