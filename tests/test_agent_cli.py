"""The `agent`, `bus-router` and `bus-command` commands: bad input, and a real router process."""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from groundstation.cli import main
from protocols.bus.query import target_sysid

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper-live.toml"


class Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


def with_bus(tmp_path: Path, table: str) -> Path:
    path = tmp_path / "mission.toml"
    path.write_text(SCENARIO.read_text() + "\n[mission.bus]\n" + table + "\n")
    return path


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--vehicle", "serial:/dev/ttyUSB0"], "--vehicle: must look like"),
        (["--vehicle", "tcp:127.0.0.1:9999"], "not in [mission] vehicles: give --robot"),
        (["--vehicle", "tcp:127.0.0.1:9999", "--robot", "7"], "--robot: must be in 0..4, got 7"),
        (["--vehicle", "tcp:127.0.0.1:5760", "--listen", "7447"], "--listen: '7447' is not an"),
    ],
)
def test_agent_refuses_a_bad_command_line(capsys, args, message):
    assert main(["agent", str(SCENARIO), *args]) == 2
    err = capsys.readouterr().err
    assert message in err
    assert err.count("\n") == 1


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ('mode = "mesh"', "mission.bus.mode: must be one of"),
        ('mode = "client"', "mission.bus.connect: client mode needs the router"),
        ("cell_m = -1", "mission.bus.cell_m: must be > 0"),
        ('name = "a/b"', "mission.bus.name: mission name 'a/b' must match"),
        ("ghost_travel_s = 1", "mission.bus.ghost_travel_s: unknown key"),
    ],
)
def test_a_bad_bus_table_names_the_field(capsys, tmp_path, table, message):
    path = with_bus(tmp_path, table)
    assert main(["agent", str(path), "--vehicle", "tcp:127.0.0.1:5760"]) == 2
    assert message in capsys.readouterr().err


def test_a_bad_agent_table_names_the_field(capsys, tmp_path):
    path = tmp_path / "mission.toml"
    path.write_text(SCENARIO.read_text() + "\n[mission.agent]\nforget_after_s = 0.5\n")
    assert main(["agent", str(path), "--vehicle", "tcp:127.0.0.1:5760"]) == 2
    assert "mission.agent.forget_after_s: must be > ghost_travel_s (1)" in capsys.readouterr().err


def test_a_scenario_without_a_mission_cannot_be_flown(capsys):
    paper = SCENARIO.parent / "paper.toml"
    assert main(["agent", str(paper), "--vehicle", "tcp:127.0.0.1:5760"]) == 2
    assert "mission: " in capsys.readouterr().err


@pytest.mark.parametrize(
    ("data", "expected"),
    [(b"", None), (b"{}", None), (b'{"sysid": 3}', 3), (b'{"sysid": null}', None)],
)
def test_command_payloads(data, expected):
    assert target_sysid(Payload(data)) == expected


@pytest.mark.parametrize(
    "data", [b"land 3", b'{"sysid": "3"}', b'{"sysid": true}', b'{"sysid": 0}', b'{"id": 3}', b"[]"]
)
def test_malformed_command_payloads_are_refused_not_read_as_everyone(data):
    with pytest.raises(ValueError, match=r"payload|sysid"):
        target_sysid(Payload(data))


def _groundstation() -> str:
    exe = shutil.which("groundstation", path=str(Path(sys.executable).parent))
    assert exe is not None
    return exe


def test_bus_router_runs_until_sigterm(free_tcp_port):
    proc = subprocess.Popen(
        [_groundstation(), "bus-router", "--listen", f"tcp/127.0.0.1:{free_tcp_port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline()
        assert re.search(rf"listening on tcp/127.0.0.1:{free_tcp_port}", line), line
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_bus_router_refuses_a_bad_endpoint(capsys):
    assert main(["bus-router", "--listen", "localhost:7447"]) == 2
    assert "--listen: 'localhost:7447' is not an endpoint" in capsys.readouterr().err


def test_bus_command_without_anyone_to_answer(capsys, tmp_path, free_tcp_port):
    path = with_bus(tmp_path, "multicast = false")
    status = main(["bus-command", str(path), "status", "--connect",
                   f"tcp/127.0.0.1:{free_tcp_port}", "--timeout", "0.5"])  # fmt: skip
    assert status == 1
    assert capsys.readouterr().out == ""
