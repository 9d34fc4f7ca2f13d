"""One key per vehicle: the service's codec signs to each vehicle with that vehicle's key and
checks each vehicle's frames with its own key and system id; a far-future timestamp never locks
a stream; keystore and credential files are checked field by field."""

from __future__ import annotations

import os
import secrets
import time
from pathlib import Path

import numpy as np
import pytest

from pdg_errors import ConfigError
from protocol.codec import Codec
from protocol.credentials import (
    load_guidance_credentials,
    load_vehicle_credentials,
    write_fleet_credentials,
)
from protocol.errors import DecodeError, EncodeError
from protocol.keystore import Keystore, VehicleKey, load_keystore
from protocol.messages import Setpoint, SetpointKind, VehicleState
from protocol.signing import SIGNING_EPOCH_UNIX_S, TIMESTAMP_UNITS_PER_S, Signing

SERVICE = (250, 191)
STATE = VehicleState(1.0, np.array([10.0, 1000.0]), np.array([1.0, -50.0]), 1900.0, 400.0)


def _fleet() -> tuple[Keystore, dict[str, VehicleKey]]:
    entries = {n: VehicleKey(n, k + 1, secrets.token_bytes(32)) for k, n in enumerate("ab")}
    return Keystore(entries.values()), entries


def _vehicle_codec(entry: VehicleKey) -> Codec:
    return Codec(entry.system_id, 1, Signing(entry.key, entry.system_id))


def _setpoint_to(service: Codec, name: str, entry: VehicleKey) -> bytes:
    sp = Setpoint(1.0, np.array([1.0, 2.0]), SetpointKind.FORCE)
    return service.encode(sp, target_system=entry.system_id, peer=name)[0]


def test_service_answers_each_vehicle_in_its_own_key() -> None:
    keystore, entries = _fleet()
    service = Codec(*SERVICE, keystore=keystore)
    a, b = _vehicle_codec(entries["a"]), _vehicle_codec(entries["b"])
    to_a = _setpoint_to(service, "a", entries["a"])
    assert isinstance(a.decode(to_a).message, Setpoint)
    with pytest.raises(DecodeError) as err:  # b cannot take what is meant for a as genuine
        b.decode(to_a)
    assert err.value.reason == "bad_signature"


def test_service_checks_each_vehicle_with_its_own_key_and_system_id() -> None:
    keystore, entries = _fleet()
    service = Codec(*SERVICE, keystore=keystore)
    a, b = _vehicle_codec(entries["a"]), _vehicle_codec(entries["b"])
    frame_a = a.encode(STATE)[0]
    assert service.decode(frame_a, "a").system_id == 1
    with pytest.raises(DecodeError) as err:  # a's frame put under b's name
        service.decode(b.encode(STATE)[0], "a")
    assert err.value.reason in ("bad_signature", "wrong_system")
    # b signing as if it were a: the right system id, but b's key
    impostor = Codec(entries["a"].system_id, 1, Signing(entries["b"].key, 1))
    with pytest.raises(DecodeError) as err:
        service.decode(impostor.encode(STATE)[0], "a")
    assert err.value.reason == "bad_signature"
    with pytest.raises(DecodeError) as err:
        service.decode(frame_a, "nobody")
    assert err.value.reason == "unknown_vehicle"


def test_without_names_the_system_id_picks_the_key() -> None:
    keystore, entries = _fleet()
    service = Codec(*SERVICE, keystore=keystore)
    frame = _vehicle_codec(entries["b"]).encode(STATE)[0]
    assert service.decode(frame, None).system_id == 2
    with pytest.raises(EncodeError) as err:
        service.encode(STATE, target_system=9)
    assert err.value.reason == "unknown_vehicle"


def test_streams_of_different_vehicles_are_apart() -> None:
    """Two vehicles with equal timestamps: neither is taken as a replay of the other."""
    keystore, entries = _fleet()
    service = Codec(*SERVICE, keystore=keystore)
    now = time.time()
    clock = lambda: now  # noqa: E731
    for name in "ab":
        entry = entries[name]
        codec = Codec(entry.system_id, 1, Signing(entry.key, 0, clock=clock))
        service.decode(codec.encode(STATE)[0], name)


def _stamped(key: bytes, seconds_ahead: float) -> bytes:
    clock = lambda: 1.7e9 + seconds_ahead  # noqa: E731
    return Codec(1, 1, Signing(key, 0, clock=clock)).encode(STATE)[0]


def test_a_far_future_timestamp_is_refused_and_locks_nothing() -> None:
    key = secrets.token_bytes(32)
    receiver = Codec(*SERVICE, Signing(key, 0, clock=lambda: 1.7e9))
    for ahead in (30.0, (2**48 - 1) / TIMESTAMP_UNITS_PER_S - (1.7e9 - SIGNING_EPOCH_UNIX_S)):
        with pytest.raises(DecodeError) as err:
            receiver.decode(_stamped(key, ahead))
        assert err.value.reason == "future"
    assert receiver.decode(_stamped(key, 0.0)).system_id == 1  # the stream still flows


def test_within_the_window_a_stream_is_ahead_by_at_most_the_window() -> None:
    key = secrets.token_bytes(32)
    now = [1.7e9]
    receiver = Codec(*SERVICE, Signing(key, 0, clock=lambda: now[0]))
    receiver.decode(_stamped(key, 1.9))  # inside the 2 s window: taken
    with pytest.raises(DecodeError):
        receiver.decode(_stamped(key, 1.0))  # older than what was taken: a replay
    now[0] += 2.0
    receiver.decode(_stamped(key, 2.0))  # the clock caught up: the stream flows again


def test_fleet_credentials_round_trip(tmp_path: Path) -> None:
    out = tmp_path / "creds"
    keystore = write_fleet_credentials(out, ["v-1", "v-2"])
    guidance = load_guidance_credentials(out / "guidance")
    assert dict(guidance.keystore) == dict(keystore)
    assert [e.system_id for e in keystore.values()] == [1, 2]
    own = load_vehicle_credentials(out / "vehicles", "v-2")
    assert own.key == keystore["v-2"]
    assert own.login.user == "v-2"
    assert not (out / "vehicles" / "v-1.toml").read_text().count(keystore["v-2"].key.hex())
    for path in out.rglob("*"):
        assert (path.stat().st_mode & 0o077) == 0, path
    with pytest.raises(ConfigError, match="exists"):
        write_fleet_credentials(out, ["v-3"])


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ('[vehicles.a]\nsystem_id = 1\nkey = "zz"\n', "vehicles.a.key"),
        ('[vehicles.a]\nsystem_id = 250\nkey = "' + "00" * 32 + '"\n', "vehicles.a.system_id"),
        ('[vehicles."a/b"]\nsystem_id = 1\nkey = "' + "00" * 32 + '"\n', "vehicles.a/b"),
        ("[other]\n", "vehicles"),
    ],
)
def test_a_bad_keystore_names_its_field(tmp_path: Path, text: str, field: str) -> None:
    path = tmp_path / "keystore.toml"
    path.write_text(text)
    os.chmod(path, 0o600)
    with pytest.raises(ConfigError) as err:
        load_keystore(path)
    assert err.value.field == field


def test_two_vehicles_with_one_system_id_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "keystore.toml"
    key = '"' + "00" * 32 + '"'
    path.write_text(
        f"[vehicles.a]\nsystem_id = 3\nkey = {key}\n[vehicles.b]\nsystem_id = 3\nkey = {key}\n"
    )
    os.chmod(path, 0o600)
    with pytest.raises(ConfigError, match="system id 3"):
        load_keystore(path)
