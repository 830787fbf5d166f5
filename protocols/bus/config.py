"""The `[mission.bus]` table: how a process joins the Zenoh bus, and the mission's key space.

    [mission.bus]
    mode = "peer"            # "peer" (default), "client" (of a router) or "router"
    listen = ["tcp/127.0.0.1:7447"]    # endpoints to accept sessions on (default: Zenoh's)
    connect = ["tcp/127.0.0.1:7448"]   # endpoints to connect to (a router, or other peers)
    multicast = true         # multicast scouting: peers on one LAN find each other unaided
    name = "paper-live"      # the <mission> key chunk (default: the scenario file's stem)
    cell_m = 40.0            # side of a spatial cell, metres (default: the neighbour reach)

    [mission.bus.tls]        # optional: mutual TLS; every endpoint must then be tls/HOST:PORT
    ca = "certs/ca.pem"      # the mission's certificate authority (PEM); paths are relative to
    certificate = "certs/gs.pem"   # the mission file's folder; this process's certificate and
    key = "certs/gs.key"     # key (`--tls-certificate/--tls-key` give another per process)
    verify_name = true       # the listener's certificate must name the host connected to

    [mission.bus.acl]        # optional, needs tls and `name`: who may write on swarm/<name>/
    publishers = ["gs", "agent-1", "agent-2"]   # certificate common names (CN)

Three ways to run (see `session` and the README):
- embedded (nothing configured): peer mode with multicast scouting; on one machine (or one LAN)
  every process finds the others, no server;
- peers with explicit endpoints (`multicast = false`, `listen`/`connect`): no multicast needed,
  e.g. on loopback or across routed networks;
- client of a router (`mode = "client"`, `connect` = the router): every session talks only to the
  router (`groundstation bus-router` or any `zenohd`), which forwards by subscription.

Every process of one mission needs the same `name` and `cell_m`; endpoints may differ per process
(`groundstation agent --listen/--connect` override them).

The guarded bus (`tls`, `acl`): only holders of a certificate signed by the mission's CA can open
a link (mutual TLS, nothing but tls links). With an ACL, every process drops what it receives
under swarm/<name>/ from a certificate whose CN is not a publisher, and that covers states,
statuses, metrics, commands (queries), queryables and replies. Anyone with a certificate may
still subscribe and read. `access_control` is the Zenoh ACL that implements it.
This module does not import Zenoh, so reading a scenario stays cheap.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from protocols.tables import ConfigError, Table

from .keys import PREFIX, check_mission

MODES = ("peer", "client", "router")
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")
#: What only the ACL's publishers may do under swarm/<mission>/ (Zenoh's message names): publish
#: (states, statuses, metrics), send commands, offer and answer the command queryable.
GUARDED_MESSAGES = ("put", "delete", "query", "declare_queryable", "reply")
_PEM_CERTIFICATE = re.compile(rb"-----BEGIN CERTIFICATE-----")
_PEM_KEY = re.compile(rb"-----BEGIN (?:EC |RSA )?PRIVATE KEY-----")


@dataclass(frozen=True)
class TlsConfig:
    """`[mission.bus.tls]`: mutual TLS. PEM files: the mission's CA, this process's certificate
    (used both to accept and to open links) and its private key (unencrypted)."""

    ca: Path
    certificate: Path
    key: Path
    #: A connecting session checks the listener's certificate names the host it connects to.
    verify_name: bool = True


@dataclass(frozen=True)
class AclConfig:
    """`[mission.bus.acl]`: the certificate common names that may write under swarm/<name>/."""

    publishers: tuple[str, ...]

    def __post_init__(self) -> None:
        if not self.publishers:
            raise ConfigError("mission.bus.acl.publishers", "must name at least one publisher")


@dataclass(frozen=True)
class BusConfig:
    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast: bool = True
    #: The mission's key chunk; None: the scenario file's stem.
    name: str | None = None
    #: Spatial cell side in metres; None: derived from the scenario (the neighbour reach).
    cell_m: float | None = None
    #: Mutual TLS; None: plain links.
    tls: TlsConfig | None = None
    #: Who may write on the mission's keys; None: everyone who can join.
    acl: AclConfig | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("mission.bus.mode", f"must be one of {', '.join(MODES)}")
        for field, endpoints in (("listen", self.listen), ("connect", self.connect)):
            for v in endpoints:
                check_endpoint(v, f"mission.bus.{field}", tls=self.tls is not None)
        if self.mode == "client" and not self.connect:
            raise ConfigError(
                "mission.bus.connect", "client mode needs the router endpoint(s) to connect to"
            )
        if self.acl is not None:
            _check_acl_needs(self.tls, self.name, "mission.bus")

    def access_control(self) -> dict | None:
        """Zenoh's `access_control` configuration for the ACL (None without one).

        By default everything is allowed (so any certificate holder can subscribe); on ingress,
        the GUARDED_MESSAGES on swarm/<name>/** are denied to every link, and allowed to links
        whose certificate CN is a publisher. Zenoh allows a message if any subject matching the
        link allows it, and within one subject a deny wins over an allow.
        """
        if self.acl is None or self.name is None:
            return None
        rule = {
            "messages": list(GUARDED_MESSAGES),
            "flows": ["ingress"],
            "key_exprs": [f"{PREFIX}/{check_mission(self.name)}/**"],
        }
        return {
            "enabled": True,
            "default_permission": "allow",
            "rules": [
                {"id": "guarded-denied", "permission": "deny", **rule},
                {"id": "guarded-allowed", "permission": "allow", **rule},
            ],
            "subjects": [
                {"id": "anyone"},  # no property: every link
                {"id": "publishers", "cert_common_names": list(self.acl.publishers)},
            ],
            "policies": [
                {"rules": ["guarded-denied"], "subjects": ["anyone"]},
                {"rules": ["guarded-allowed"], "subjects": ["publishers"]},
            ],
        }


def _check_acl_needs(tls: TlsConfig | None, name: str | None, path: str) -> None:
    if tls is None:
        raise ConfigError(
            f"{path}.acl", "needs [mission.bus.tls]: its publishers are certificate common names"
        )
    if name is None:
        raise ConfigError(
            f"{path}.name", "is required with [mission.bus.acl]: the ACL guards swarm/<name>/"
        )


def for_tool(
    bus: BusConfig | None,
    *,
    mode: str | None = None,
    connect: Sequence[str] = (),
    multicast: bool = True,
) -> BusConfig:
    """The bus of a command-line tool (`bus-command`, `view --bus`): it never listens, it is a
    peer (or client) that connects; ``mode``, ``connect`` and ``multicast`` override the file."""
    bus = bus or BusConfig()
    changes: dict = {"listen": ()}
    if mode:
        changes["mode"] = mode
    elif bus.mode == "router":
        changes["mode"] = "peer"
    if connect:
        tls = bus.tls is not None
        changes["connect"] = tuple(check_endpoint(v, "--connect", tls=tls) for v in connect)
    if not multicast:
        changes["multicast"] = False
    return dataclasses.replace(bus, **changes)


def with_identity(bus: BusConfig, certificate: Path | None, key: Path | None) -> BusConfig:
    """``bus`` with this process's own certificate and key (`--tls-certificate`, `--tls-key`,
    relative to the working directory) instead of the mission file's."""
    if certificate is None and key is None:
        return bus
    if certificate is None or key is None:
        missing = "--tls-certificate" if certificate is None else "--tls-key"
        raise ConfigError(missing, "--tls-certificate and --tls-key go together")
    if bus.tls is None:
        raise ConfigError("--tls-certificate", "the mission has no [mission.bus.tls]")
    tls = dataclasses.replace(
        bus.tls,
        certificate=check_pem(certificate.absolute(), "--tls-certificate", key=False),
        key=check_pem(key.absolute(), "--tls-key", key=True),
    )
    return dataclasses.replace(bus, tls=tls)


def check_endpoint(text: str, field: str, *, tls: bool = False) -> str:
    """An endpoint ``proto/address``; with ``tls`` (a guarded bus) only ``tls/...``."""
    if not isinstance(text, str) or not _ENDPOINT.match(text):
        raise ConfigError(field, f"{text!r} is not an endpoint like 'tcp/127.0.0.1:7447'")
    if tls and not text.startswith("tls/"):
        raise ConfigError(
            field, f"{text!r}: with [mission.bus.tls] every endpoint must be tls/HOST:PORT"
        )
    return text


def check_pem(path: Path, field: str, *, key: bool) -> Path:
    """``path`` if it is a readable PEM certificate (or, with ``key``, an unencrypted private
    key); a ConfigError naming ``field`` otherwise."""
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ConfigError(field, f"cannot read {path}: {err.strerror or err}") from None
    if key:
        pattern, what = _PEM_KEY, "an unencrypted PEM private key"
    else:
        pattern, what = _PEM_CERTIFICATE, "a PEM certificate"
    if not pattern.search(data):
        raise ConfigError(field, f"{path} is not {what}")
    return path


def _pem_file(t: Table, name: str, base_dir: Path, *, key: bool) -> Path:
    value = t.raw(name)
    if not isinstance(value, str) or not value:
        raise ConfigError(t.field(name), "must be a file name")
    path = Path(value) if Path(value).is_absolute() else (base_dir / value).absolute()
    return check_pem(path, t.field(name), key=key)


def parse_tls(t: Table, base_dir: Path) -> TlsConfig:
    """`[mission.bus.tls]`: every file required and read now, relative to ``base_dir``."""
    ca = _pem_file(t, "ca", base_dir, key=False)
    certificate = _pem_file(t, "certificate", base_dir, key=False)
    key = _pem_file(t, "key", base_dir, key=True)
    verify_name = t.boolean("verify_name", True)
    t.finish()
    return TlsConfig(ca, certificate, key, verify_name)


def parse_acl(t: Table) -> AclConfig:
    """`[mission.bus.acl]`: ``publishers``, a non-empty array of certificate common names."""
    value = t.raw("publishers")
    if (
        not isinstance(value, list)
        or not value
        or not all(isinstance(v, str) and v.strip() and v.isprintable() for v in value)
    ):
        raise ConfigError(t.field("publishers"), "must be a non-empty array of common names")
    t.finish()
    return AclConfig(tuple(value))


def parse_bus(t: Table, base_dir: Path = Path()) -> BusConfig:
    """The `[mission.bus]` table; all keys optional. ``base_dir``: the folder the TLS files are
    relative to (the mission file's)."""
    mode = t.string("mode", "peer", choices=MODES)
    tls = parse_tls(t.table("tls"), base_dir) if t.has("tls") else None
    endpoints = {}
    for key in ("listen", "connect"):
        value = t.raw(key, [])
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(t.field(key), "must be an array of endpoint strings")
        endpoints[key] = tuple(check_endpoint(v, t.field(key), tls=tls is not None) for v in value)
    multicast = t.boolean("multicast", True)
    name = t.raw("name", None)
    if name is not None:
        if not isinstance(name, str):
            raise ConfigError(t.field("name"), "must be a string")
        try:
            check_mission(name)
        except ValueError as err:
            raise ConfigError(t.field("name"), str(err)) from None
    cell_m = t.number("cell_m", gt=0.0) if t.has("cell_m") else None
    acl = parse_acl(t.table("acl")) if t.has("acl") else None
    t.finish()
    if mode == "client" and not endpoints["connect"]:
        raise ConfigError(
            t.field("connect"), "client mode needs the router endpoint(s) to connect to"
        )
    if acl is not None:
        _check_acl_needs(tls, name, t.path)
    return BusConfig(
        mode, endpoints["listen"], endpoints["connect"], multicast, name, cell_m, tls, acl
    )
