"""Swarm addressing (system ids, networks, ports) and home layout."""

from __future__ import annotations

import doctest
import itertools
import math

import numpy as np
import pymap3d
import pytest

from protocols.tables import ConfigError
from sim_vehicle import layout
from sim_vehicle.config import SwarmConfig


def test_system_ids_wrap_into_networks_of_250_with_one_udp_port_each() -> None:
    cfg = SwarmConfig(count=600, tcp_base=5760, udp_out=("127.0.0.1", 14550))
    assert [cfg.sysid(i) for i in (0, 249, 250, 499, 500, 599)] == [1, 250, 1, 250, 1, 100]
    assert [cfg.network(i) for i in (0, 249, 250, 599)] == [0, 0, 1, 2]
    assert cfg.udp_target(250) == ("127.0.0.1", 14551)
    assert cfg.tcp_port(3) == 5790  # ArduPilot SITL's 5760 + 10 i
    shifted = SwarmConfig(count=20, sysid_base=241, tcp_base=0)
    assert [shifted.sysid(i) for i in (0, 9, 10)] == [241, 250, 241]
    assert shifted.tcp_port(7) == 0  # any free port


def test_homes_are_spaced_as_asked_around_the_origin() -> None:
    origin = (47.4, 8.5, 430.0)
    homes = layout.home_positions(origin, 9, 7.5, "grid")
    enu = np.array(pymap3d.geodetic2enu(homes[:, 0], homes[:, 1], homes[:, 2], *origin)).T
    np.testing.assert_allclose(enu.mean(axis=0), 0.0, atol=1e-6)  # centred on the origin
    nearest = [min(math.dist(a, b) for j, b in enumerate(enu) if j != i) for i, a in enumerate(enu)]
    np.testing.assert_allclose(nearest, 7.5, atol=1e-6)
    np.testing.assert_allclose(enu[:, 2], 0.0, atol=1e-3)
    line = layout.home_offsets_enu(4, 2.0, "line")
    assert [b[0] - a[0] for a, b in itertools.pairwise(line)] == [2.0, 2.0, 2.0]


def test_layout_doctests() -> None:
    assert doctest.testmod(layout).failed == 0


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"udp_out": ("", 14550)}, "udp_out"),
        ({"udp_out": ("127.0.0.1", 65535), "count": 300}, "udp_out.port"),
        ({"mavlink_version": 3}, "mavlink_version"),
        ({"physics_hz": 5.0}, "physics_hz"),
        ({"params": {"GUID_TIMEOUT": float("nan")}}, "params.GUID_TIMEOUT"),
        ({"gcs_failsafe": "panic"}, "gcs_failsafe"),
        ({"layout": "circle"}, "layout"),
    ],
)
def test_invalid_configurations_name_the_field(changes, field) -> None:
    with pytest.raises(ConfigError) as err:
        SwarmConfig(**{"tcp_base": 0, **changes})
    assert err.value.field == field
