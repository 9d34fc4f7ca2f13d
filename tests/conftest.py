"""Signing is on by default, so every test runs with a key: a fresh one per test in
$PDG_MAVLINK_KEY, which in-process links read and ``pdg`` subprocesses inherit."""

from __future__ import annotations

import pytest

from protocol.signing import DEFAULT_KEY_ENV, generate_key


@pytest.fixture(autouse=True)
def mavlink_key(monkeypatch: pytest.MonkeyPatch) -> str:
    """The test's signing key (hex), also set as $PDG_MAVLINK_KEY."""
    key = generate_key()
    monkeypatch.setenv(DEFAULT_KEY_ENV, key)
    return key
