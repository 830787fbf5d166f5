"""`groundstation signing keygen | setup | disable`, as processes, against the emulator."""

from __future__ import annotations

import asyncio
import os
import sys
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import Packer
from protocols.mavlink.signing import read_key
from protocols.mavlink.transport import connect_stream
from sim_vehicle.config import SwarmConfig
from sim_vehicle.server import Swarm

MAV = mavlink2
pytestmark = pytest.mark.timeout(90)
CLI = [sys.executable, "-m", "groundstation.cli"]


async def groundstation(*args: str) -> tuple[int, str, str]:
    proc = await asyncio.create_subprocess_exec(
        *CLI, *args, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
    )
    out, err = await proc.communicate()
    return proc.returncode or 0, out.decode(), err.decode()


def endpoint(swarm: Swarm, i: int) -> str:
    host, port = swarm.endpoints(i).tcp
    return f"tcp:{host}:{port}"


@pytest.mark.asyncio
async def test_keygen_setup_refusals_and_disable(tmp_path: Path) -> None:
    key_file = tmp_path / "swarm.key"
    rc, out, _ = await groundstation("signing", "keygen", str(key_file))
    assert rc == 0
    assert out.startswith("key ")
    assert "(mode 0600)" in out
    assert os.stat(key_file).st_mode & 0o777 == 0o600
    rc, _, err = await groundstation("signing", "keygen", str(key_file))
    assert rc == 2
    assert "exists: a key is never overwritten" in err
    key = read_key(key_file)
    # DISARM_DELAY 0: the armed vehicle stays armed on the ground however slowly the CLI starts.
    config = SwarmConfig(count=2, tcp_base=0, boot_time_s=0.5, speedup=2.0,
                         params={"DISARM_DELAY": 0.0})  # fmt: skip
    async with Swarm(config) as swarm:
        # Vehicle 2 is armed (over its trusted TCP link): it must be refused, in one line.
        conn = await connect_stream(lambda *_: None, *swarm.endpoints(1).tcp)
        await swarm.wait_until(lambda: swarm.vehicle(1).home_set, 10)
        packer = Packer(255, 190)
        for command, params in ((MAV.MAV_CMD_DO_SET_MODE, (1, 4)),
                                (MAV.MAV_CMD_COMPONENT_ARM_DISARM, (1,))):  # fmt: skip
            p = [*params, *[0.0] * (7 - len(params))]
            conn.send(packer.pack(MAV.MAVLink_command_long_message(2, 1, command, 0, *p)))
        await swarm.wait_until(lambda: swarm.truth(1).armed, 10)
        rc, out, _ = await groundstation(
            "signing", "setup", "--key", str(key_file), endpoint(swarm, 0), endpoint(swarm, 1)
        )
        lines = out.splitlines()
        assert rc == 1
        assert lines[0] == (
            f"vehicle 1 on {endpoint(swarm, 0)}: signing set up with key "
            f"{lines[0].split('key ')[1].split(';')[0]}; it signs its frames"
        )
        assert lines[1] == (
            f"vehicle 2 on {endpoint(swarm, 1)}: armed; a vehicle refuses signing setup when armed"
        )
        assert swarm.vehicle(0).signing.key == key
        assert swarm.vehicle(1).signing.key is None
        rc, out, _ = await groundstation("signing", "disable", endpoint(swarm, 0))
        assert rc == 0
        assert (
            out.strip()
            == f"vehicle 1 on {endpoint(swarm, 0)}: signing off; it sends unsigned frames"
        )
        assert not swarm.vehicle(0).signing.active
        conn.close()


@pytest.mark.asyncio
async def test_a_px4_vehicle_stays_unsigned_and_a_loose_key_file_is_refused(
    tmp_path: Path,
) -> None:
    key_file = tmp_path / "swarm.key"
    key_file.write_text("ab" * 32)
    key_file.chmod(0o644)
    rc, _, err = await groundstation("signing", "setup", "--key", str(key_file), "tcp:x:1")
    assert rc == 2
    assert f"error: --key: {key_file} has mode 0644: a key must be 0600 or stricter" in err
    key_file.chmod(0o600)
    rc, _, err = await groundstation("signing", "setup", "--key", str(key_file), "tcp:nowhere")
    assert rc == 2
    assert "tcp:nowhere" in err
    config = SwarmConfig(count=1, tcp_base=0, boot_time_s=0.5, speedup=2.0, flavour="px4")
    async with Swarm(config) as swarm:
        rc, out, _ = await groundstation(
            "signing", "setup", "--key", str(key_file), "--timeout", "3", endpoint(swarm, 0)
        )
        assert rc == 1
        assert out.strip() == (
            f"vehicle 1 on {endpoint(swarm, 0)}: still unsigned after SETUP_SIGNING "
            "(its autopilot may not support signing)"
        )
