"""Fixtures of the mock-vehicle tests: an in-thread ``MockServer`` with pymavlink clients."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from _mavclient import MavClient, ServerThread  # noqa: E402

from mock_vehicle.server import ServerConfig  # noqa: E402


@dataclass
class MockEnv:
    """A running in-process server and the clients talking to it."""

    server: ServerThread
    client: MavClient
    """Bound to the port vehicle 0's onboard link sends to (like MAVSDK's udpin)."""
    gcs: MavClient | None = None
    """Bound to the port the GCS links send to, if the GCS link is enabled."""
    extra: list[MavClient] = field(default_factory=list)

    @property
    def vehicle(self) -> Any:
        return self.server.vehicle(0)

    def new_client(self, **kwargs: Any) -> MavClient:
        c = MavClient(**kwargs)
        c.target = self.server.vehicle_addr(0)
        self.extra.append(c)
        return c


@pytest.fixture
def mock_env() -> Iterator[Any]:
    """Factory: ``mock_env(count=1, gcs=False, **ServerConfig fields)`` -> MockEnv."""
    envs: list[MockEnv] = []

    def make(count: int = 1, gcs: bool = False, onboard_to_client: bool = True,
             client_kwargs: dict[str, Any] | None = None, **config: Any) -> MockEnv:
        client = MavClient(**(client_kwargs or {}))
        gcs_client = MavClient() if gcs else None
        cfg = ServerConfig(
            count=count,
            onboard_port=client.port if onboard_to_client else 0,
            bind_port=0,
            gcs_port=gcs_client.port if gcs_client else None,
            gcs_bind_port=0,
        )
        cfg = replace(cfg, **config)
        server = ServerThread(cfg)
        client.target = server.vehicle_addr(0)
        if gcs_client is not None:
            gcs_client.target = server.vehicle_addr(0, link=1)
        env = MockEnv(server, client, gcs_client)
        envs.append(env)
        return env

    yield make
    for env in envs:
        env.server.close()
        for c in [env.client, env.gcs, *env.extra]:
            if c is not None:
                c.close()
