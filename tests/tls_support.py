"""Certificates for tests of Zenoh over TLS on loopback, made with the openssl
command line: a lab CA, the rig's certificate for 127.0.0.1 and client
certificates named by their common names."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

EC = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes")


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=30)


def make_certs(d: Path, clients: tuple[str, ...]) -> Path:
    """``ca.pem``, ``rig.pem``/``rig.key`` (CN and IP SAN 127.0.0.1) and
    ``<cn>.pem``/``<cn>.key`` for each client in ``d``; skip without openssl."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed")
    (d / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1\n")
    _openssl("req", "-x509", *EC, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
             "-subj", "/CN=rigctl test ca", cwd=d)  # fmt: skip
    for who, cn in (("rig", "127.0.0.1"), *((c, c) for c in clients)):
        _openssl("req", *EC, "-keyout", f"{who}.key", "-out", f"{who}.csr", "-subj", f"/CN={cn}",
                 cwd=d)  # fmt: skip
        _openssl("x509", "-req", "-in", f"{who}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
                 "-CAcreateserial", "-out", f"{who}.pem", "-days", "2", "-extfile", "ext.cnf",
                 cwd=d)  # fmt: skip
    return d
