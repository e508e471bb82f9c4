"""Zenoh session settings, key expressions and authentication on loopback."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import time

import pytest
import zenoh

from rigctl.config import RigConfig, TlsConfig
from rigctl.errors import ConfigError
from rigctl.monitoring.attach import NullMonitor, open_monitor
from rigctl.monitoring.session import (
    KeyExpressions,
    build_zenoh_config,
    config_from_monitoring,
    resolve_prefix,
    rig_keys,
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(cfg: zenoh.Config, key: str):
    return json.loads(cfg.get_json(key))


def test_default_rig_session_stays_on_loopback_without_multicast():
    cfg = config_from_monitoring(RigConfig().monitoring)
    assert _get(cfg, "mode") == "peer"
    assert _get(cfg, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _get(cfg, "connect/endpoints") == []
    assert _get(cfg, "scouting/multicast/enabled") is False


def test_empty_listen_replaces_zenohs_listen_everywhere_default():
    # Zenoh's own default for a peer is tcp/[::]:0, every interface.
    assert "tcp/[::]:0" in zenoh.Config().get_json("listen/endpoints")
    cfg = build_zenoh_config(mode="peer", listen=[], connect=["tcp/127.0.0.1:9"])
    assert _get(cfg, "listen/endpoints") == []
    assert _get(cfg, "connect/endpoints") == ["tcp/127.0.0.1:9"]


def test_overrides_and_multicast_only_when_configured():
    mon = RigConfig.model_validate(
        {"monitoring": {"multicast_scouting": True, "mode": "client"}}
    ).monitoring
    cfg = config_from_monitoring(mon, listen=[], connect=["tcp/127.0.0.1:7000"], mode="peer")
    assert _get(cfg, "scouting/multicast/enabled") is True
    assert _get(cfg, "mode") == "peer"
    assert _get(cfg, "listen/endpoints") == []


def test_tls_and_user_password_map_to_zenoh_keys():
    tls = TlsConfig(
        root_ca_certificate="/etc/rig/ca.pem",
        connect_certificate="/etc/rig/c.pem",
        connect_private_key="/etc/rig/c.key",
        listen_certificate="/etc/rig/l.pem",
        listen_private_key="/etc/rig/l.key",
    )
    cfg = build_zenoh_config(
        mode="router",
        listen=["tls/10.0.0.5:7447"],
        connect=[],
        tls=tls,
        user="rig",
        password="pw",
        auth_dictionary_file="/etc/rig/users",
    )
    t = _get(cfg, "transport/link/tls")
    assert t["root_ca_certificate"] == "/etc/rig/ca.pem"
    assert (t["connect_certificate"], t["connect_private_key"]) == (
        "/etc/rig/c.pem",
        "/etc/rig/c.key",
    )
    assert (t["listen_certificate"], t["listen_private_key"]) == (
        "/etc/rig/l.pem",
        "/etc/rig/l.key",
    )
    assert t["enable_mtls"] is True
    auth = _get(cfg, "transport/auth/usrpwd")
    assert auth == {"user": "rig", "password": "pw", "dictionary_file": "/etc/rig/users"}


def test_server_only_tls_does_not_ask_for_client_certificates():
    cfg = build_zenoh_config(
        mode="peer",
        listen=[],
        connect=["tls/rig:7447"],
        tls=TlsConfig(root_ca_certificate="/ca.pem"),
    )
    assert _get(cfg, "transport/link/tls")["enable_mtls"] is None
    explicit = build_zenoh_config(
        mode="peer",
        listen=["tls/127.0.0.1:7447"],
        connect=[],
        tls=TlsConfig(root_ca_certificate="/ca.pem", enable_mtls=True),
    )
    assert _get(explicit, "transport/link/tls")["enable_mtls"] is True


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mode": "broker"}, "monitoring.mode 'broker' is not one of peer, client, router"),
        ({"listen": ["127.0.0.1:7447"]}, "monitoring.listen: endpoint '127.0.0.1:7447'"),
        ({"connect": ["/tmp/x"]}, "monitoring.connect: endpoint '/tmp/x'"),
        ({"user": "alice"}, "user and monitoring.password must be set together"),
        ({"password": "pw"}, "user and monitoring.password must be set together"),
    ],
)
def test_bad_settings_name_the_field(kwargs, match):
    args = {"mode": "peer", "listen": [], "connect": [], **kwargs}
    with pytest.raises(ConfigError, match=match):
        build_zenoh_config(**args)


def test_key_expressions_under_the_rig_prefix():
    keys = rig_keys(RigConfig())
    assert keys.prefix == "rigctl/sim-rig"
    assert (keys.state, keys.samples, keys.iteration, keys.events, keys.info, keys.abort) == (
        "rigctl/sim-rig/state",
        "rigctl/sim-rig/samples",
        "rigctl/sim-rig/iteration",
        "rigctl/sim-rig/events",
        "rigctl/sim-rig/info",
        "rigctl/sim-rig/cmd/abort",
    )
    assert keys.all == "rigctl/sim-rig/**"
    assert KeyExpressions(resolve_prefix("lab/{rig}/", "r2")).samples == "lab/r2/samples"


@pytest.mark.parametrize(
    ("template", "match"),
    [
        ("lab/*/{rig}", "wildcard"),
        ("lab//{rig}", "empty key chunk"),
        ("", "empty key chunk"),
        ("lab/$x", "wildcard"),
    ],
)
def test_bad_prefixes_are_refused(template, match):
    with pytest.raises(ConfigError, match=match):
        resolve_prefix(template, "sim-rig")


def test_monitoring_disabled_gives_a_null_monitor():
    rig = RigConfig.model_validate({"monitoring": {"enabled": False}})
    mon = open_monitor(rig)
    assert isinstance(mon, NullMonitor) and mon.error is None and mon.consumers == ()
    assert isinstance(open_monitor(RigConfig(), enabled=False), NullMonitor)
    mon.publish_iteration({"iteration": 1})  # no-ops, no errors
    mon.close()


def test_endpoint_in_use_warns_or_raises_when_required():
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        rig = RigConfig.model_validate({"monitoring": {"listen": [f"tcp/127.0.0.1:{port}"]}})
        mon = open_monitor(rig)
        assert isinstance(mon, NullMonitor)
        assert "Address already in use" in mon.error and "/root/.cargo" not in mon.error
        with pytest.raises(ConfigError, match="cannot open the Zenoh session"):
            open_monitor(rig, required=True)


def test_user_password_authentication_on_loopback(tmp_path):
    users = tmp_path / "users.txt"
    users.write_text("alice:secret\nrig:rigpw\n")
    port = free_port()
    router = zenoh.open(
        build_zenoh_config(
            mode="router",
            listen=[f"tcp/127.0.0.1:{port}"],
            connect=[],
            user="rig",
            password="rigpw",
            auth_dictionary_file=str(users),
        )
    )
    try:
        ep = [f"tcp/127.0.0.1:{port}"]
        ok = zenoh.open(
            build_zenoh_config(
                mode="client", listen=[], connect=ep, user="alice", password="secret"
            )
        )
        assert ok.info.routers_zid()
        ok.close()
        for user, password in (("alice", "wrong"), (None, None)):
            with pytest.raises(zenoh.ZError, match="Unable to connect"):
                zenoh.open(
                    build_zenoh_config(
                        mode="client", listen=[], connect=ep, user=user, password=password
                    )
                )
    finally:
        router.close()


# ------------------------------------------------------------------------- TLS


def _openssl(*args: str, cwd) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=30)


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    """A lab CA, a rig and a monitor certificate for 127.0.0.1, and a foreign CA."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    d = tmp_path_factory.mktemp("tls")
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")
    (d / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1\n")
    for ca in ("ca", "other"):
        _openssl(
            "req",
            "-x509",
            *ec,
            "-keyout",
            f"{ca}.key",
            "-out",
            f"{ca}.pem",
            "-days",
            "2",
            "-subj",
            f"/CN=rigctl test {ca}",
            cwd=d,
        )
    for who in ("rig", "mon"):
        _openssl(
            "req",
            *ec,
            "-keyout",
            f"{who}.key",
            "-out",
            f"{who}.csr",
            "-subj",
            "/CN=127.0.0.1",
            cwd=d,
        )
        _openssl(
            "x509",
            "-req",
            "-in",
            f"{who}.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            f"{who}.pem",
            "-days",
            "2",
            "-extfile",
            "ext.cnf",
            cwd=d,
        )
    return d


def _tls_router(certs, port, **extra):
    tls = TlsConfig(
        root_ca_certificate=str(certs / "ca.pem"),
        listen_certificate=str(certs / "rig.pem"),
        listen_private_key=str(certs / "rig.key"),
        **extra,
    )
    return zenoh.open(
        build_zenoh_config(mode="router", listen=[f"tls/127.0.0.1:{port}"], connect=[], tls=tls)
    )


def _tls_client(port, tls):
    return zenoh.open(
        build_zenoh_config(mode="client", listen=[], connect=[f"tls/127.0.0.1:{port}"], tls=tls)
    )


def test_tls_on_loopback_carries_data_and_refuses_a_foreign_ca(certs):
    port = free_port()
    router = _tls_router(certs, port)
    try:
        client = _tls_client(port, TlsConfig(root_ca_certificate=str(certs / "ca.pem")))
        got = []
        sub = client.declare_subscriber("rigctl/x/**", lambda s: got.append(s.payload.to_bytes()))
        time.sleep(0.2)
        router.put("rigctl/x/state", b'{"state": "idle"}')
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
        assert got == [b'{"state": "idle"}']
        sub.undeclare()
        client.close()
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            _tls_client(port, TlsConfig(root_ca_certificate=str(certs / "other.pem")))
        with pytest.raises(zenoh.ZError, match="Unable to connect"):  # plain TCP to a TLS port
            zenoh.open(
                build_zenoh_config(mode="client", listen=[], connect=[f"tcp/127.0.0.1:{port}"])
            )
    finally:
        router.close()


def test_mutual_tls_requires_a_client_certificate(certs):
    port = free_port()
    router = _tls_router(certs, port, enable_mtls=True)
    try:
        with pytest.raises(zenoh.ZError, match="Unable to connect"):
            _tls_client(port, TlsConfig(root_ca_certificate=str(certs / "ca.pem")))
        ok = _tls_client(
            port,
            TlsConfig(
                root_ca_certificate=str(certs / "ca.pem"),
                connect_certificate=str(certs / "mon.pem"),
                connect_private_key=str(certs / "mon.key"),
            ),
        )
        assert ok.info.routers_zid()
        ok.close()
    finally:
        router.close()
