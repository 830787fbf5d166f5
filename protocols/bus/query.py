"""Operator commands over the bus: a query on `swarm/<mission>/command/<verb>`, every answer back.

Each agent (or the central service) that takes the command answers with one JSON object
({"sysid", "answer"} from an agent, {"service": true, "answer"} from the central service) or an
error reply ({"error"}). Replies all come on the query's key, so consolidation is off (Zenoh would
otherwise keep one). Commands are idempotent (start, pause, resume, land, rtl, status), which is
what lets `send_command` repeat a query until every expected answer has come in.
"""

from __future__ import annotations

import json
import time

import zenoh

from . import keys
from .config import BusConfig
from .session import open_session


def ask(
    session: zenoh.Session, mission: str, verb: str, body: dict | None, timeout_s: float
) -> list[dict]:
    """One query; returns the answers (error replies as {"error": text})."""
    replies = session.get(
        keys.command_key(mission, verb),
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
        payload=json.dumps(body) if body is not None else None,
        timeout=timeout_s,
    )
    out = []
    for reply in replies:
        if reply.ok is not None:
            data = reply.ok.payload.to_bytes()
        else:
            data = json.dumps({"error": reply.err.payload.to_bytes().decode("utf-8", "replace")})
        try:
            out.append(json.loads(data))
        except ValueError:
            out.append({"error": f"not JSON: {data[:80]!r}"})
    return out


def source(answer: dict) -> tuple:
    """Who answered: the central service, or an agent by (sysid, robot); an agent that has not
    found its vehicle yet answers with sysid null, so its robot index tells it apart."""
    if answer.get("service"):
        return ("service",)
    if "answer" not in answer:
        return ("error",)
    return (answer.get("sysid"), answer.get("robot"))


def answered(answers: list[dict], expect: int) -> bool:
    """The central service answered, or ``expect`` distinct agents did."""
    sources = {source(a) for a in answers if "answer" in a}
    return ("service",) in sources or len(sources) >= expect


def collect(
    session: zenoh.Session,
    mission: str,
    verb: str,
    body: dict | None,
    timeout_s: float,
    expect: int = 1,
) -> list[dict]:
    """Repeat the query (it is idempotent) until ``answered`` or the timeout; one answer per
    source (`source`), the latest."""
    deadline = time.monotonic() + timeout_s
    by_source: dict[object, dict] = {}
    while True:
        left = deadline - time.monotonic()
        for a in ask(session, mission, verb, body, max(0.05, min(0.5, left))):
            by_source[source(a)] = a
        answers = list(by_source.values())
        if answered(answers, expect) or time.monotonic() >= deadline:
            return answers
        time.sleep(0.05)


def send_command(
    bus: BusConfig,
    mission: str,
    verb: str,
    body: dict | None = None,
    timeout_s: float = 2.0,
    expect: int = 1,
) -> list[dict]:
    """Open a session, send one command (see `collect`), close it."""
    session = open_session(bus)
    try:
        return collect(session, mission, verb, body, timeout_s, expect)
    finally:
        session.close()


MAX_FILE_NAME = 4096


def command_file(payload) -> str:
    """The NAME of a `density` command's payload, exactly {"file": NAME} with NAME a non-empty
    string of at most MAX_FILE_NAME characters (stripped); ValueError otherwise. The density
    goes to every receiver: it takes no sysid."""
    data = payload.to_bytes() if payload is not None else b""
    try:
        body = json.loads(data) if data.strip() else {}
    except (ValueError, UnicodeDecodeError, RecursionError):
        raise ValueError("the payload is not JSON") from None
    name = body.get("file") if isinstance(body, dict) and set(body) == {"file"} else None
    if not isinstance(name, str) or not name.strip() or len(name) > MAX_FILE_NAME:
        raise ValueError('density needs the payload {"file": NAME}, a file name and nothing else')
    return name.strip()


def target_sysid(payload) -> int | None:
    """The N of a command's {"sysid": N} payload; None without one; ValueError if malformed.

    A malformed payload is refused rather than read as "everyone": `land` meant for one vehicle
    must never land the swarm."""
    data = payload.to_bytes() if payload is not None else b""
    if not data.strip():
        return None
    try:
        body = json.loads(data)
    except (ValueError, UnicodeDecodeError):
        raise ValueError("the payload is not JSON") from None
    except RecursionError:  # e.g. b"[" * 100_000: json gives up, and so do we
        raise ValueError("the payload is nested too deep") from None
    if not isinstance(body, dict) or set(body) - {"sysid"}:
        raise ValueError('the payload must be {} or {"sysid": N}')
    sysid = body.get("sysid")
    if sysid is None:
        return None
    if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 65535:
        raise ValueError(f"sysid must be an integer 1..65535, got {sysid!r}")
    return sysid
