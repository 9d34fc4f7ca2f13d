"""Fixtures that start the real guidance service as a subprocess and always stop it.

The service reads the test's signing key from a file (``--key-file``), the in-process
vehicles from $PDG_MAVLINK_KEY (tests/conftest.py): both ways of configuring it are flown.
"""

from __future__ import annotations

import contextlib
import os
import socket
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Literal

import pytest

from protocol.signing import DEFAULT_KEY_ENV
from service.launcher import ServiceProcess, free_port


def start_service(
    tmp_path: Path,
    *,
    config_path: Path | None = None,
    transport: Literal["zenoh", "udp"] = "zenoh",
    signed: bool = True,
) -> ServiceProcess:
    """``pdg service`` (service.launcher) with the test's key in a file, its own environment
    without the key, up and serving; ``signed=False``: --insecure-no-signing."""
    port = free_port(socket.SOCK_DGRAM if transport == "udp" else socket.SOCK_STREAM)
    key_file = None
    if signed:
        key_file = tmp_path / "service.key"
        key_file.write_text(os.environ[DEFAULT_KEY_ENV])
        key_file.chmod(0o600)
    service = ServiceProcess(
        tmp_path,
        port,
        key_file=key_file,
        signed=signed,
        transport=transport,
        config_path=config_path,
        env={k: v for k, v in os.environ.items() if k != DEFAULT_KEY_ENV},
    )
    try:
        service.wait_up()
    except BaseException:
        service.kill()
        raise
    return service


@pytest.fixture
def service_factory(tmp_path: Path) -> Iterator[Callable[..., ServiceProcess]]:
    """Start services with :func:`start_service`; every one is stopped at the test's end."""
    with contextlib.ExitStack() as stack:

        def factory(
            config_path: Path | None = None, transport: Literal["zenoh", "udp"] = "zenoh"
        ) -> ServiceProcess:
            return stack.enter_context(
                start_service(tmp_path, config_path=config_path, transport=transport)
            )

        yield factory
