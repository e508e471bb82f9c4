"""Fixtures of the service tests (helpers in tests/service_support.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.service_support import Service, free_port, write_rig


@pytest.fixture
def service_factory(tmp_path):
    started: list[Service] = []

    def make(
        *args: str,
        lease_s: float = 1.0,
        extra: str = "",
        service_extra: str = "",
        folder: Path | None = None,
    ):
        folder = folder or tmp_path
        port = free_port()
        cfg = write_rig(
            folder / "rig.toml",
            folder,
            port,
            lease_s=lease_s,
            extra=extra,
            service_extra=service_extra,
        )
        svc = Service(folder, cfg, port, *args)
        started.append(svc)
        svc.wait_ready()
        return svc

    yield make
    for svc in started:
        svc.kill()
