"""A secured Zenoh network for tests (issue 13): credentials (and for ``"tls"`` a throw-away CA) written
into a directory, a router endpoint on a free loopback port, and what each process needs to log in.

Used by the kit (``SitlOptions(security=...)``), by the tests that fly several vehicles on one secured
router, and by ``benchmarks/bench_secure.py``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from qdelay_sitl.config.paths import config_file
from qdelay_sitl.launcher import free_ports
from qdelay_sitl.zenoh_security import ClientAuth, Credentials, generate_credentials

SECURITY = ("open", "usrpwd", "tls")


@dataclass(frozen=True)
class SecureNetwork:
    """One router's endpoint and files. ``security``: ``open`` (no login), ``usrpwd``, ``tls``."""

    security: str
    endpoint: str
    credentials: Credentials | None
    ca: object = None  # qdelay_sitl.tls_ca.LabCa for "tls"
    vehicles: tuple[str, ...] = ()

    @property
    def router_args(self) -> list[str]:
        """Arguments of ``qdelay-sitl router`` for this network."""
        args = ["--listen", self.endpoint]
        if self.credentials is not None:
            args += ["--credentials", str(self.credentials.dictionary)]
            for v in self.vehicles:
                args += ["--vehicle", v]
        if self.ca is not None:
            r = self.ca.files("router")
            args += ["--tls-ca", str(r.ca), "--tls-cert", str(r.certificate), "--tls-key", str(r.private_key)]
        return args

    def auth(self, user: str) -> ClientAuth | None:
        """The ``ClientAuth`` of ``user`` (a ``<v>.plant`` / ``<v>.gateway`` / ``<name>.observer``)."""
        if self.credentials is None:
            return None
        return ClientAuth(user, self.credentials.password_file(user),
                          self.ca.files(user) if self.ca is not None else None)

    def process_table(self, user: str) -> dict:
        """``[plant]`` / ``[gateway]`` keys of a SITL config: a client of the router, logged in as ``user``."""
        t: dict = {"zenoh": str(config_file("zenoh/client.json5")), "listen": [], "connect": [self.endpoint]}
        a = self.auth(user)
        if a is not None:
            t.update(username=a.username, password_file=str(a.password_file))
            if a.tls is not None:
                t.update(tls_ca=str(a.tls.ca), tls_certificate=str(a.tls.certificate),
                         tls_private_key=str(a.tls.private_key))
        return t


def secure_network(directory: str | Path, vehicles: Sequence[str], security: str,
                   observers: Sequence[str] = ("kit",)) -> SecureNetwork:
    """Files for ``security`` in ``directory`` and a free router port (see the module docstring)."""
    if security not in SECURITY:
        raise ValueError(f"security must be one of {SECURITY}, got {security!r}")
    d = Path(directory)
    (port,) = free_ports(1)
    proto = "tls" if security == "tls" else "tcp"
    ep = f"{proto}/127.0.0.1:{port}"
    if security == "open":
        return SecureNetwork(security, ep, None, None, tuple(vehicles))
    creds = generate_credentials(d, vehicles, observers)
    ca = None
    if security == "tls":
        from qdelay_sitl.tls_ca import make_test_ca

        ca = make_test_ca(d, ["router", *sorted(creds.password_files)])
    return SecureNetwork(security, ep, creds, ca, tuple(vehicles))
