"""The ``sim-vehicle`` command: flags, configuration errors, and a real run in a subprocess."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from sim_vehicle import SwarmConfig
from sim_vehicle.cli import build_parser, config_from_args, main
from sim_vehicle.faults import FaultKind
from sim_vehicle.probe import Probe

MAV = mavlink2
pytestmark = pytest.mark.timeout(60)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--count", "0"], "count: must be ≥ 1"),
        (["--origin", "1,2"], "origin: must be LAT,LON,ALT"),
        (["--origin", "1,2,x"], "origin: must be three numbers"),
        (["--origin", "91,0,0"], "origin.lat: must be ≤ 90"),
        (["--udp-out", "nohostport"], "udp_out: must be HOST:PORT"),
        (["--param", "GUID_TIMEOUT"], "param: must be NAME=VALUE"),
        (["--param", "NOT_A_PARAM=1"], "params.NOT_A_PARAM: unknown ardupilot parameter"),
        (["--flavour", "px4", "--param", "GUID_TIMEOUT=1"], "unknown px4 parameter"),
        (["--loss", "120"], "loss: must be a percentage"),
        (["--kill", "5@7", "--count", "2"], "fault_events[0].index: must be in 0..1"),
        (["--link-cut", "5"], "a link cut needs a duration"),
        (["--no-tcp"], "tcp_base: no endpoint"),
        (["--speedup", "0"], "speedup: must be > 0"),
        (["--sysid-base", "251"], "sysid_base: must be in 1..250"),
        (["--count", "20", "--tcp-base", "65500"], "tcp_base: 20 vehicles need ports"),
    ],
)
def test_configuration_errors_name_the_field_in_one_line(argv, message, capsys) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ")
    assert message in err
    assert err.count("\n") == 1


def test_no_traceback_from_the_installed_entry_point() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "sim_vehicle.cli", "--count", "-3"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == "error: count: must be ≥ 1, got -3"


def test_fault_flags_become_scheduled_events() -> None:
    args = build_parser().parse_args(
        ["--count", "4", "--kill", "30@2", "--link-cut", "20:5", "--gps-degraded", "40:10@1",
         "--battery-failsafe", "60", "--duplicate-sysid", "10@0", "--refuse-arm", "0@3",
         "--refuse-arm", "5:30", "--loss", "5", "--latency", "80", "--jitter", "20",
         "--gcs-failsafe", "rtl", "--param", "GUID_TIMEOUT=2"]
    )  # fmt: skip
    config = config_from_args(args)
    events = {(e.kind, e.at_s, e.index, e.duration_s) for e in config.fault_events}
    assert events == {
        (FaultKind.KILL, 30.0, 2, 0.0),
        (FaultKind.LINK_CUT, 20.0, None, 5.0),
        (FaultKind.GPS_DEGRADED, 40.0, 1, 10.0),
        (FaultKind.BATTERY_FAILSAFE, 60.0, None, 0.0),
        (FaultKind.DUPLICATE_SYSID, 10.0, 0, 0.0),
        (FaultKind.ARM_REFUSED, 0.0, 3, 0.0),
        (FaultKind.ARM_REFUSED, 5.0, None, 30.0),
    }
    assert (config.faults.loss, config.faults.latency_s, config.faults.jitter_s) == (
        0.05,
        0.08,
        0.02,
    )
    assert config.gcs_failsafe == "rtl"
    assert config.params["GUID_TIMEOUT"] == 2.0


def test_the_command_serves_vehicles_until_terminated() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.cli", "--count", "2", "--tcp-base", "0",
         "--boot-time", "0", "--speedup", "4", "--mavlink", "1", "--kill", "4@0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        lines = [proc.stdout.readline() for _ in range(2)]
        ports = [int(line.split()[5].rsplit(":", 1)[1]) for line in lines]
        assert [line.split()[:4] for line in lines] == [
            ["vehicle", "0", "sysid", "1"],
            ["vehicle", "1", "sysid", "2"],
        ]
        probe = Probe(f"tcp:127.0.0.1:{ports[1]}", target=(2, 1))
        try:
            hb = probe.wait("HEARTBEAT")
            assert hb.get_msgbuf()[0] == mavlink2.PROTOCOL_MARKER_V1  # --mavlink 1
            request = (MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)
            assert probe.command(MAV.MAV_CMD_REQUEST_MESSAGE, *request) == MAV.MAV_RESULT_ACCEPTED
        finally:
            probe.close()
        dead = Probe(f"tcp:127.0.0.1:{ports[0]}", target=(1, 1))
        try:
            dead.wait("HEARTBEAT")
            # --kill 4@0: vehicle 0 goes silent at t = 4 s (1 s of wall time at speedup 4).
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline:
                try:
                    dead.wait("HEARTBEAT", timeout=1.0)
                except AssertionError:
                    break
            else:
                pytest.fail("vehicle 0 kept sending heartbeats")
        finally:
            dead.close()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_the_default_origin_is_the_configs_to_the_last_digit() -> None:
    # The CLI's default is a string parsed like a user's --origin; rounding it would move every
    # home away from the origin a mission (scenarios/paper-live.toml) is laid out around.
    config = config_from_args(build_parser().parse_args([]))
    assert config.origin == SwarmConfig().origin
