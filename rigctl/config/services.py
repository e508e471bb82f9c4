"""What runs beside the loop: live monitoring over Zenoh (and its TLS
files), streaming recording and ``rigctl serve``."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from rigctl.config.bounds import ConfigModel

__all__ = ["MonitoringConfig", "RecordingConfig", "ServiceConfig", "TlsConfig"]


class TlsConfig(ConfigModel):
    """Certificate files (paths) for Zenoh ``tls/`` endpoints; the mapping to
    Zenoh's keys is in :mod:`rigctl.monitoring.session`."""

    root_ca_certificate: str
    connect_certificate: str | None = None
    connect_private_key: str | None = None
    listen_certificate: str | None = None
    listen_private_key: str | None = None
    enable_mtls: bool | None = Field(
        None,
        description="mutual TLS: a listener requires client certificates, a connecting "
        "session presents one; default on when connect_certificate and connect_private_key are set",
    )


class MonitoringConfig(ConfigModel):
    """Live publication over Eclipse Zenoh.

    The defaults keep everything on loopback: multicast scouting off, one
    listening endpoint on ``tcp/127.0.0.1``. A deployment that leaves the
    machine sets ``listen``/``connect`` and, usually, ``tls`` and a user.
    """

    enabled: bool = True
    mode: Literal["peer", "client", "router"] = "peer"
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"], max_length=32)
    connect: list[str] = Field(default_factory=list, max_length=32)
    multicast_scouting: bool = False
    key_prefix: str = Field("rigctl/{rig}", description="{rig} is replaced by the rig name")
    block_period_s: float = Field(
        0.02, ge=0.001, le=1.0, description="sample block publication period (s)"
    )
    tls: TlsConfig | None = None
    user: str | None = None
    password: str | None = None
    auth_dictionary_file: str | None = Field(
        None, description="user:password lines a listening session accepts (Zenoh usrpwd)"
    )


class RecordingConfig(ConfigModel):
    """Streaming MCAP recording."""

    chunk_period_s: float = Field(
        0.5, gt=0, le=1.0, description="flush a chunk at least this often (s)"
    )
    queue_blocks: int = Field(
        256, ge=4, le=10_000, description="blocks the loop may queue before dropping"
    )


class ServiceConfig(ConfigModel):
    """``rigctl serve``: the rig as a long-running service (docs/service.md)."""

    state_dir: str = Field(
        "rigctl-service",
        min_length=1,
        description="directory of the service's drives, recordings, sessions and log "
        "(relative to the working directory)",
    )
    lock_dir: str | None = Field(
        None,
        description="directory of the rig lock files (default $XDG_RUNTIME_DIR/rigctl, "
        "else <tmp>/rigctl-<uid>)",
    )
    lease_timeout_s: float = Field(
        3.0,
        ge=0.2,
        le=600.0,
        description="a lease not renewed for this long expires: a moving rig ramps to rest (s)",
    )
    access: list[str] = Field(
        default_factory=list,
        max_length=256,
        description="who may take the lease when authentication is configured: 'cert:<CN>' "
        "for a mutual-TLS client certificate, a user name for user/password logins",
    )
    # Well above the stalls measured in a loaded service process (up to
    # 0.5 s), well below what a lab would tolerate of a rig left playing
    # without its recorder.
    parent_timeout_s: float = Field(
        2.0,
        ge=0.1,
        le=60.0,
        description="the real-time process takes its controlling process (the service, or "
        "rigctl play in real time) as hung when it has not beaten for this long, and ramps a "
        "moving rig to rest (s)",
    )
    hold_period_s: float = Field(
        0.01,
        ge=0.001,
        le=0.05,
        description="period of the supervised hold at rest between jobs (s)",
    )
    zero_frames: int = Field(
        500, ge=10, le=100_000, description="frames averaged by 'zero' at rest"
    )
    max_upload_bytes: int = Field(
        64 * 2**20, ge=1024, le=2**30, description="largest drives/put request (bytes)"
    )
