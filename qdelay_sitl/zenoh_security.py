"""Securing the Zenoh link (issue 13): user + password authentication, an access-control list generated
from the vehicle list, and (optionally) mutual TLS.

Zenoh 1.10 pieces used (checked against the eclipse-zenoh 1.10.2 wheel):

* ``transport/auth/usrpwd``: the router reads ``dictionary_file`` (lines ``user:password``) and refuses
  a session whose ``user`` / ``password`` are missing or wrong ("Unable to connect" on the client).
* ``access_control``: ``default_permission = "deny"``, ``rules`` (messages x flows x key expressions),
  ``subjects`` (``usernames``, ``cert_common_names``; the properties of one subject are AND-ed) and
  ``policies`` tying rules to subjects. Enforced by the router on each client's face: *ingress* is what
  the client sends (its puts, declarations), *egress* what the router forwards to it.
* ``transport/link/tls``: ``root_ca_certificate``, ``listen_certificate`` / ``listen_private_key``
  (router), ``connect_certificate`` / ``connect_private_key`` (clients), ``enable_mtls``.

Roles come from the user name, ``<prefix>.<role>``:

=====================  =====================================================================================
``<vehicle>.gateway``  puts that vehicle's command keys (``motors``, ``outer``) and ``onboard/config``;
                       declares ``alive/gateway``; subscribes to (and receives) that vehicle's keys only
``<vehicle>.plant``    puts that vehicle's ``state``, ``link``, ``onboard/status``; declares ``alive/plant``;
                       subscribes to that vehicle's keys only
``fleet.plant``,       a fleet process (issue 10: one plant or gateway process serving every vehicle, ``up
``fleet.gateway``      --secure --vehicles N``): the rights of ``<vehicle>.plant`` / ``.gateway`` for every
                       vehicle of the router's fleet (its ``--vehicle`` list), nothing else
``<name>.observer``    subscribes (samples and liveliness) to ``qdelay/**``; puts nothing
=====================  =====================================================================================

Anything else is denied (``default_permission = "deny"``); in particular nobody may put
``qdelay/<v>/delay/set`` (a test-bench knob: change delay on an open link). Passwords live in files
(one password per file for a client, the dictionary for the router), never on a command line or in a
log; files this module writes are created 0600.
"""

from __future__ import annotations

import json
import logging
import os
import re
import secrets
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from qdelay_sitl.strict import ConfigError, read_text
from qdelay_sitl.wire import keys

log = logging.getLogger(__name__)

ROLES = ("plant", "gateway", "observer")
FLEET = "fleet"  # user prefix of a process serving the whole fleet (never a vehicle id)
_USER_RE = re.compile(r"^[A-Za-z0-9_\-]{1,64}\.(plant|gateway|observer)$")

# message kinds of zenoh's access_control rules
_SUBSCRIBE = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
_RECEIVE = ["put", "delete", "declare_subscriber", "liveliness_token", "declare_liveliness_subscriber", "reply"]


def username(vehicle: str, role: str) -> str:
    """The user name of ``role`` (plant / gateway) of ``vehicle``, or of an observer named ``vehicle``."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    return f"{keys.check_vehicle(vehicle)}.{role}"


def parse_username(user: str) -> tuple[str, str]:
    """``(prefix, role)`` of a user name ``<prefix>.<role>``; ValueError if it does not follow it."""
    m = _USER_RE.match(user)
    if not m:
        raise ValueError(f"user name {user!r} must be <vehicle>.plant, <vehicle>.gateway or <name>.observer "
                         "(<vehicle>/<name>: 1-64 of [A-Za-z0-9_-])")
    return user.rsplit(".", 1)[0], m.group(1)


# ---- files ---------------------------------------------------------------------------------------------
def write_secret(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` readable by its owner only (0600, also when the file existed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode("utf-8"))
    finally:
        os.close(fd)
    return path


def _warn_if_shared(path: Path) -> None:
    try:
        mode = path.stat().st_mode
    except OSError:
        return
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        log.warning("%s is readable by group or others (mode %o): chmod %s it", path, stat.S_IMODE(mode),
                    "700" if stat.S_ISDIR(mode) else "600")


def read_credentials(path: str | Path) -> dict[str, str]:
    """The router's dictionary ``user:password`` per line (blank lines ignored, as zenoh does).

    Stricter than zenoh: every user name must be ``<prefix>.<role>`` and appear once, so the ACL means
    what the file says. Raises ``ConfigError`` naming the line (never its password).
    """
    p = Path(path)
    text = read_text(p, "credentials file")
    users: dict[str, str] = {}
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line:
            continue
        user, sep, pw = line.partition(":")
        user, pw = user.strip(), pw.strip()
        where = f"line {n}"
        if not sep:
            raise ConfigError(p, where, "expected user:password")
        if not user or not pw:
            raise ConfigError(p, where, "empty user or password")
        try:
            parse_username(user)
        except ValueError as e:
            raise ConfigError(p, where, str(e)) from None
        if user in users:
            raise ConfigError(p, where, f"user {user!r} listed twice")
        users[user] = pw
    if not users:
        raise ConfigError(p, None, "no user:password line")
    _warn_if_shared(p)
    return users


def read_password_file(path: str | Path) -> str:
    """A client's password: the file's first line, stripped. ``ConfigError`` if missing or empty."""
    p = Path(path)
    text = read_text(p, "password file")
    pw = text.strip().splitlines()[0].strip() if text.strip() else ""
    if not pw:
        raise ConfigError(p, None, "password file is empty")
    _warn_if_shared(p)
    return pw


@dataclass(frozen=True)
class Credentials:
    """Files written by ``generate_credentials``: the router's dictionary and one password file per user."""

    dictionary: Path
    password_files: dict  # user name -> Path

    def password_file(self, user: str) -> Path:
        return self.password_files[user]


def generate_credentials(directory: str | Path, vehicles: Sequence[str],
                         observers: Sequence[str] = ("kit",), fleet: bool = False) -> Credentials:
    """Fresh random passwords for ``<v>.plant`` / ``<v>.gateway`` of every vehicle, ``<o>.observer`` of
    every observer name and (``fleet``) ``fleet.plant`` / ``fleet.gateway``, written 0600 into
    ``directory``: ``credentials`` (the router's ``--credentials`` file) and ``<user>.password`` (a
    client's ``password_file``)."""
    d = Path(directory)
    for v in vehicles:
        if v == FLEET:
            raise ValueError(f"vehicle id {FLEET!r} is reserved for the user of a fleet process")
    users = [username(v, r) for v in vehicles for r in ("plant", "gateway")]
    users += [username(o, "observer") for o in observers]
    if len(set(users)) != len(users):
        raise ValueError(f"a vehicle or observer is named twice: {', '.join(sorted(users))}")
    if d.is_dir():  # not ours: its mode stays the user's
        _warn_if_shared(d)
    else:
        d.mkdir(parents=True)
        os.chmod(d, 0o700)
    if fleet:
        users += [f"{FLEET}.plant", f"{FLEET}.gateway"]
    pws = {u: secrets.token_urlsafe(24) for u in users}
    files = {u: write_secret(d / f"{u}.password", pws[u] + "\n") for u in users}
    dictionary = write_secret(d / "credentials", "".join(f"{u}:{pws[u]}\n" for u in users))
    return Credentials(dictionary, files)


# ---- the access-control list ------------------------------------------------------------------------------
def vehicles_of(users: Iterable[str]) -> list[str]:
    """Vehicle ids named by the plant / gateway users of a credentials dictionary (sorted)."""
    return sorted({p for p, r in map(parse_username, users) if r != "observer" and p != FLEET})


def acl(users: Iterable[str], vehicles: Sequence[str] | None = None, by_cert: bool = False) -> dict:
    """The ``access_control`` block for these users (see the module docstring for the rights).

    Args:
        users: user names of the credentials dictionary.
        vehicles: the fleet; plant / gateway users of other vehicles get no rights. Default: every
            vehicle the users name.
        by_cert: also require the TLS certificate's common name to equal the user name (mutual TLS).
    """
    users = sorted(set(users))
    fleet = sorted(set(vehicles if vehicles is not None else vehicles_of(users)))
    for v in fleet:
        keys.check_vehicle(v)
        if v == FLEET:
            raise ValueError(f"vehicle id {FLEET!r} is reserved for the user of a fleet process")
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []

    def rule(rid: str, messages: list[str], flow: str, key_exprs: list[str]) -> str:
        rules.append({"id": rid, "messages": messages, "flows": [flow], "permission": "allow",
                      "key_exprs": key_exprs})
        return rid

    for v in fleet:
        b = keys.base(v)
        rule(f"{v}-receive", _RECEIVE, "egress", [f"{b}/**"])
        rule(f"{v}-subscribe", _SUBSCRIBE, "ingress", [f"{b}/**"])
        rule(f"{v}-gateway-put", ["put"], "ingress",
             [keys.motors(v), keys.outer(v), keys.onboard_config(v)])
        rule(f"{v}-gateway-token", ["liveliness_token"], "ingress", [keys.alive(v, "gateway")])
        rule(f"{v}-plant-put", ["put"], "ingress", [keys.state(v), keys.link(v), keys.onboard_status(v)])
        rule(f"{v}-plant-token", ["liveliness_token"], "ingress", [keys.alive(v, "plant")])
    if any(parse_username(u)[1] == "observer" for u in users):
        rule("observer-receive", _RECEIVE, "egress", ["qdelay/**"])
        rule("observer-subscribe", _SUBSCRIBE, "ingress", ["qdelay/**"])
    for u in users:
        prefix, role = parse_username(u)
        if role == "observer":
            mine = ["observer-receive", "observer-subscribe"]
        elif prefix == FLEET and fleet:
            mine = [f"{v}-{r}" for v in fleet for r in ("receive", "subscribe", f"{role}-put", f"{role}-token")]
        elif prefix in fleet:
            mine = [f"{prefix}-receive", f"{prefix}-subscribe", f"{prefix}-{role}-put", f"{prefix}-{role}-token"]
        else:
            log.warning("user %s: vehicle %s is not in the fleet %s: no rights", u, prefix, fleet)
            continue
        subject = {"id": u, "usernames": [u]}
        if by_cert:
            subject["cert_common_names"] = [u]
        subjects.append(subject)
        policies.append({"id": u, "rules": mine, "subjects": [u]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# ---- applying it to zenoh configs -----------------------------------------------------------------------
@dataclass(frozen=True)
class TlsFiles:
    """PEM files of one side of a TLS link: the CA that signs the peers, this side's certificate and key."""

    ca: Path
    certificate: Path | None = None
    private_key: Path | None = None

    def check(self, where: str) -> None:
        if (self.certificate is None) != (self.private_key is None):
            raise ConfigError(where, "tls", "give both a certificate and its private key, or neither")
        for p in (self.ca, self.certificate, self.private_key):
            if p is not None and not Path(p).is_file():
                raise ConfigError(where, "tls", f"file not found: {p}")


@dataclass(frozen=True)
class ClientAuth:
    """How a plant / gateway / observer session proves who it is (SITL config keys ``username``,
    ``password_file``, ``tls_ca``, ``tls_certificate``, ``tls_private_key``)."""

    username: str | None = None
    password_file: Path | None = None
    tls: TlsFiles | None = None

    def apply(self, cfg, where: str) -> None:
        """Insert the credentials (password read from its file now) and TLS files into zenoh ``cfg``."""
        if self.username is not None:
            pw = read_password_file(self.password_file)
            cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(self.username))
            cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(pw))
        if self.tls is not None:
            self.tls.check(where)
            cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(self.tls.ca)))
            if self.tls.certificate is not None:
                cfg.insert_json5("transport/link/tls/connect_certificate", json.dumps(str(self.tls.certificate)))
                cfg.insert_json5("transport/link/tls/connect_private_key", json.dumps(str(self.tls.private_key)))
                cfg.insert_json5("transport/link/tls/enable_mtls", "true")

    def describe(self) -> str:
        parts = [f"user {self.username}"] if self.username else []
        if self.tls is not None:
            parts.append("mutual TLS" if self.tls.certificate is not None else "TLS")
        return ", ".join(parts) or "no authentication"


def router_json5(dictionary_file: str, users: Iterable[str], vehicles: Sequence[str] | None = None,
                 listen: Sequence[str] = ("tcp/0.0.0.0:7447",)) -> str:
    """A router config (JSON5, plain JSON here) for ``zenohd -c``: listen endpoints, no multicast,
    usrpwd with ``dictionary_file`` (the path as the router sees it, e.g. inside its container) and the
    generated ACL. Used for the docker compose secure mode."""
    doc = {"mode": "router", "listen": {"endpoints": list(listen)}, "scouting": {"multicast": {"enabled": False}},
           "transport": {"auth": {"usrpwd": {"dictionary_file": dictionary_file}}},
           "access_control": acl(users, vehicles)}
    return "// generated by `qdelay-sitl credentials --zenohd-config` (issue 13); regenerate, don't edit\n" + \
        json.dumps(doc, indent=2) + "\n"


def secure_router(cfg, credentials: str | Path | None, vehicles: Sequence[str] | None = None,
                  tls: TlsFiles | None = None) -> str:
    """Turn a router's zenoh ``cfg`` secure: authentication from ``credentials`` (dictionary file) with
    the generated ACL, and mutual TLS when ``tls`` (CA + router certificate) is given. Returns a
    one-line summary for the log (user names and counts, never a password)."""
    parts = []
    if credentials is not None:
        users = read_credentials(credentials)
        cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(Path(credentials).resolve())))
        try:
            block = acl(users, vehicles, by_cert=tls is not None and tls.certificate is not None)
        except ValueError as e:  # a vehicle id that cannot be a key chunk, or the reserved one
            raise ConfigError(credentials, "vehicle", str(e)) from None
        cfg.insert_json5("access_control", json.dumps(block))
        parts.append(f"usrpwd ({len(users)} users), ACL default deny over vehicles "
                     f"{sorted(set(vehicles)) if vehicles is not None else vehicles_of(users)}: "
                     + " ".join(s["id"] for s in block["subjects"]))
    if tls is not None:
        tls.check("--tls")
        if tls.certificate is None:
            raise ConfigError("--tls", "tls", "the router needs its own certificate and private key")
        cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(tls.ca)))
        cfg.insert_json5("transport/link/tls/listen_certificate", json.dumps(str(tls.certificate)))
        cfg.insert_json5("transport/link/tls/listen_private_key", json.dumps(str(tls.private_key)))
        cfg.insert_json5("transport/link/tls/enable_mtls", "true")
        parts.append("mutual TLS")
    return "; ".join(parts) if parts else "open (no authentication, no access control)"
