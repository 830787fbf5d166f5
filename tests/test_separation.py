"""Closest approach on the vehicles' own local estimates, read back from a run's tlog."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.cli import main
from groundstation.vehicles.frames import MissionFrame

MAV = mavlink2
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper-live.toml"
FRAME = MissionFrame(-35.363262, 149.165237, 584.0, 10.0)


def write_tlog(path: Path, frames: list[tuple[float, int, object]]) -> None:
    """pymavlink's tlog: each frame after its big-endian µs Unix time."""
    packers = {}
    with path.open("wb") as out:
        for t, sysid, msg in frames:
            mav = packers.setdefault(sysid, MAV.MAVLink(None, sysid, 1))
            out.write(struct.pack(">Q", int((1.7e9 + t) * 1e6)) + msg.pack(mav))


def run_dir(tmp_path: Path, offset_m: float) -> Path:
    """Two vehicles with EKF origins 20 m apart (east), whose local paths pass ``offset_m``
    apart at the same height; a third crosses them below 1 m, which does not count."""
    origins = {1: (0.0, 0.0), 2: (20.0, 0.0), 3: (10.0, 0.0)}
    frames = []
    for sysid, (e, n) in origins.items():
        lat, lon = FRAME.geodetic_from_enu(np.array([[e, n, 0.0]]))
        origin = MAV.MAVLink_gps_global_origin_message(
            round(lat[0] * 1e7), round(lon[0] * 1e7), 584000, 0
        )
        frames.append((0.0, sysid, origin))  # fmt: skip
    for k in range(201):  # 20 s at 10 Hz
        t = 0.1 * k
        up = min(5.0, t)  # climb to 5 m
        east = -5.0 + t  # vehicle 1 flies east, vehicle 2 west, `offset_m` apart north
        frames.append((t, 1, MAV.MAVLink_local_position_ned_message(0, 0.0, east, -up, 0, 0, 0)))
        frames.append((t, 2, MAV.MAVLink_local_position_ned_message(
            0, offset_m, 5.0 - t, -up, 0, 0, 0)))  # fmt: skip
        frames.append((t, 3, MAV.MAVLink_local_position_ned_message(0, 0.0, 0.0, -0.5, 0, 0, 0)))
    out = tmp_path / "run"
    out.mkdir()
    write_tlog(out / "telemetry.tlog", frames)
    shutil.copyfile(SCENARIO, out / "scenario.toml")
    return out


@pytest.mark.parametrize(("offset_m", "status"), [(3.0, 0), (2.0, 1)])
def test_the_closest_approach_is_found_on_each_vehicle_s_own_frame(tmp_path, capsys, offset_m,
                                                                   status) -> None:  # fmt: skip
    assert main(["separation", str(run_dir(tmp_path, offset_m))]) == status
    out = capsys.readouterr().out
    # Vehicle 1 at local east −5 + t, vehicle 2 at 20 + 5 − t (its origin is 20 m east): they
    # meet in east at t = 15 s, offset_m apart north.
    assert f"vehicles 1 and 2: {offset_m:.2f} m at t = 15.0 s" in out
    assert "vehicles 1 and 3" not in out  # vehicle 3 never rose 1 m above its pad
    assert ("kept" if status == 0 else "NOT KEPT") in out
