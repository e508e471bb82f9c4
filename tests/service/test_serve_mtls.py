"""Mutual TLS on loopback: the service's access list names one client
certificate; that client gets the lease, another certificate of the same CA
is refused it, and a client without a certificate cannot even connect.
Certificates are made in the test with the openssl command line. Every
subprocess is ended by its pid."""

from __future__ import annotations

import pytest

from rigctl.client import CommandRefused, RigClient, ServiceUnavailable
from rigctl.config import TlsConfig
from tests.service_support import PREFIX, Service, free_port
from tests.tls_support import make_certs

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def _client(certs, endpoint, who):
    extra = (
        {}
        if who is None
        else {
            "connect_certificate": str(certs / f"{who}.pem"),
            "connect_private_key": str(certs / f"{who}.key"),
        }
    )
    tls = TlsConfig(root_ca_certificate=str(certs / "ca.pem"), **extra)
    return RigClient([endpoint], PREFIX, client=who or "nobody", tls=tls, timeout_s=10.0)


def test_the_access_list_names_who_may_take_the_lease(tmp_path):
    (tmp_path / "tls").mkdir()
    certs = make_certs(tmp_path / "tls", ("bob", "carol"))
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    cfg = tmp_path / "rig.toml"
    cfg.write_text(
        "[monitoring]\n"
        f'listen = ["{endpoint}"]\n'
        "[monitoring.tls]\n"
        f'root_ca_certificate = "{certs / "ca.pem"}"\n'
        f'listen_certificate = "{certs / "rig.pem"}"\n'
        f'listen_private_key = "{certs / "rig.key"}"\n'
        "enable_mtls = true\n"
        "[service]\n"
        f'state_dir = "{tmp_path / "state"}"\n'
        f'lock_dir = "{tmp_path / "lock"}"\n'
        'access = ["cert:bob"]\n'
        "zero_frames = 50\n"
    )
    svc = Service(tmp_path, cfg, port)
    try:
        svc.wait_ready()
        # a client without a certificate: the mutual-TLS listener refuses the connection
        with pytest.raises(ServiceUnavailable, match="cannot connect"):
            _client(certs, endpoint, None).open()
        # carol's certificate is of the lab's CA, but not in the access list
        with _client(certs, endpoint, "carol") as carol:
            st = carol.status()  # she may watch
            assert st["authentication"] == "mtls" and st["lease"] is None
            with pytest.raises(CommandRefused, match=r"cert:carol is not in service\.access"):
                carol.acquire()
        # bob's is: the lease is his, under his certificate's name
        with _client(certs, endpoint, "bob") as bob:
            got = bob.acquire()
            assert got["identity"] == "cert:bob"
            assert bob.status()["lease"]["identity"] == "cert:bob"
        log = svc.log()
        refused = [r for r in log if r["command"] == "lease/acquire" and not r["accepted"]]
        assert [r["client"] for r in refused] == ["carol"]
    finally:
        svc.kill()
