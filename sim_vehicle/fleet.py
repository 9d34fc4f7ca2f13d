"""One thread flies a whole fleet of SITL vehicles.

Each vehicle's transport calls back when a frame is queued for it; the loop then drains only
the vehicles that have something, and otherwise sleeps until the earliest timer of any vehicle
(a sample end, a setpoint timeout, a re-announce, a delayed frame of a fault model). With one
thread there is no contention for the GIL between vehicles, which with a thread per vehicle
costs more than the vehicles' own physics once a few dozen fly in realtime.

Each turn of the loop is batched: the vehicles whose sample became due in it (lockstep: those
whose setpoint arrived; realtime: those whose sample ended) hand their sample to the turn's
batch instead of flying it (:meth:`~sim_vehicle.runtime.VehicleRuntime.defer_steps`), and the
turn flies them all at once, one :func:`~sim_vehicle.dynamics.propagate_many` per mission
(:func:`sim_vehicle.lander.step_many`), before each vehicle publishes its next state. The
failsafe, tlog, ground link and fault model stay each vehicle's own.
"""

from __future__ import annotations

import heapq
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Protocol

from protocol.errors import TransportTimeout
from sim_vehicle.lander import step_many
from sim_vehicle.runtime import STOP_POLL_S, VehicleRuntime


class Notifying(Protocol):
    """A transport that can call back when a frame is queued for it."""

    def set_notify(self, callback: Callable[[], None] | None) -> None: ...


DRAIN_BATCH = 256
"""Most payloads taken from one vehicle's link in one call, where the link can take several
(``MavlinkLink.recv_many``)."""
PUMP_POLL_S = 0.0005
"""How often a fleet with a shared subscriber that cannot wake it looks for frames when
nothing else is due [s]."""


def can_fly_together(runtimes: Sequence[VehicleRuntime]) -> bool:
    """True when every vehicle's transport can notify (zenoh, in-memory, and their faulty
    wrappers); a UDP socket cannot, and such vehicles fly a thread each."""
    return all(callable(getattr(r.link.transport, "set_notify", None)) for r in runtimes)


def _transport_hint(runtime: VehicleRuntime, now: float) -> float | None:
    """When the transport itself next needs a look (a fault model's delayed frame)."""
    hint = getattr(runtime.link.transport, "seconds_to_next_event", None)
    if hint is None:
        return None
    seconds = hint()
    return None if seconds is None else now + max(seconds, 0.0)


def _guarded(runtime: VehicleRuntime, action: Callable[[], None]) -> None:
    """One vehicle's failure ends that vehicle's run, never the fleet's."""
    try:
        action()
    except Exception as err:
        runtime.fail(type(err).__name__, str(err))


def fly_batch(batch: list[VehicleRuntime]) -> list[VehicleRuntime]:
    """Fly every sample handed to ``batch`` at once, then let each vehicle carry on (publish
    its next state, or finish); returns the vehicles flown, and empties ``batch`` (a vehicle
    carrying on may hand a new sample to it: that one is flown too)."""
    flown: list[VehicleRuntime] = []
    while batch:
        pending = [r for r in batch if r.pending_force is not None]
        forces = [r.pending_force for r in pending if r.pending_force is not None]
        batch.clear()
        try:
            step_many([r.lander for r in pending], forces)
        except Exception as err:  # nothing in the batch flew: each vehicle's run ends
            for runtime in pending:
                runtime.fail(type(err).__name__, str(err))
            continue
        for runtime in pending:
            _guarded(runtime, runtime.complete_step)
        flown += pending
    return flown


def fly_fleet(
    runtimes: Sequence[VehicleRuntime],
    stop: threading.Event,
    clock: Callable[[], float] = time.monotonic,
    pump: Callable[[], int] | None = None,
    pump_wakes: Callable[[Callable[[], None] | None], None] | None = None,
) -> None:
    """Fly every runtime to its end on this thread (their summaries are on the runtimes).

    ``pump``, when given, hands the frames a shared subscriber has queued to the vehicles'
    transports (:class:`protocol.zenoh_transport.ZenohFleetInbox`); the loop then calls it on
    every turn. ``pump_wakes``, when given, registers a callback that the shared subscriber
    calls when it has queued something (as a vehicle's transport does): the loop then sleeps
    until something is due; without it, it looks at least every ``PUMP_POLL_S``."""
    wake = threading.Event()
    ready: deque[int] = deque()
    for i, runtime in enumerate(runtimes):
        transport: Notifying = runtime.link.transport  # type: ignore[assignment]

        def notify(i: int = i) -> None:  # runs on a transport thread: enqueue and return
            ready.append(i)
            wake.set()

        transport.set_notify(notify)
    if pump_wakes is not None:
        pump_wakes(wake.set)
    index = {id(runtime): i for i, runtime in enumerate(runtimes)}
    batch: list[VehicleRuntime] = []
    for runtime in runtimes:
        runtime.defer_steps(batch)
    timers: list[tuple[float, int]] = []
    armed: list[float | None] = [None] * len(runtimes)  # the live timer of each vehicle
    done = [False] * len(runtimes)

    def arm(i: int) -> None:
        runtime = runtimes[i]
        deadline = runtime.next_deadline()
        if deadline is not None:
            hint = _transport_hint(runtime, clock())
            if hint is not None:
                deadline = min(deadline, hint)
        if deadline != armed[i]:
            armed[i] = deadline
            if deadline is not None:
                heapq.heappush(timers, (deadline, i))

    def drain(i: int) -> None:
        runtime = runtimes[i]
        link, on_message = runtime.link, runtime.on_message
        recv_many = getattr(link, "recv_many", None)
        while not runtime.finished:
            try:  # everything queued in one call where the link can, else one at a time
                received = [link.recv(0.0)] if recv_many is None else recv_many(0.0, DRAIN_BATCH)
            except TransportTimeout:
                return
            for rx in received:
                if runtime.finished:
                    return
                on_message(rx)
            if recv_many is not None and len(received) < DRAIN_BATCH:
                return  # all that was queued: what comes later notifies again

    def drain_guarded(i: int) -> None:
        _guarded(runtimes[i], lambda: drain(i))

    def drain_ready(touched: set[int]) -> None:
        while ready:
            i = ready.popleft()
            if i not in touched:
                touched.add(i)
                drain_guarded(i)

    try:
        for i, runtime in enumerate(runtimes):
            _guarded(runtime, runtime.start)
            arm(i)
        active = len(runtimes)
        while active:
            if stop.is_set():
                for runtime in runtimes:
                    runtime.stop()
                return
            wake.clear()
            if pump is not None:
                pump()  # queues frames and marks their vehicles ready, on this thread
            touched: set[int] = set()
            drain_ready(touched)
            while timers and timers[0][0] <= clock():
                deadline, i = heapq.heappop(timers)
                if deadline != armed[i]:
                    continue  # superseded by a later arm
                armed[i] = None
                drain_guarded(i)  # a fault model releases what fell due; queued ones first
                _guarded(runtimes[i], runtimes[i].on_timer)
                touched.add(i)
                if pump is not None:
                    pump()
                while ready:  # setpoints that came in meanwhile go before the next timer
                    j = ready.popleft()
                    touched.add(j)
                    drain_guarded(j)
            for runtime in fly_batch(batch):
                touched.add(index[id(runtime)])
            for i in touched:
                arm(i)
                if runtimes[i].finished and not done[i]:
                    done[i] = True
                    active -= 1
            wait = (timers[0][0] - clock()) if timers else STOP_POLL_S
            if pump is not None and pump_wakes is None:
                wait = min(wait, PUMP_POLL_S)
            if wait > 0.0 and not ready:
                wake.wait(min(wait, STOP_POLL_S))
    finally:
        if pump_wakes is not None:
            pump_wakes(None)
        for runtime in runtimes:
            runtime.defer_steps(None)
            runtime.link.transport.set_notify(None)  # type: ignore[attr-defined]
