"""Router: binding by (sysid, compid), duplicate ids from other sources, rebinding after silence."""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.router import RouteEventKind, Router

MAV = mavlink2


def frame(sysid: int, compid: int = 1):
    """A message as the parser returns it (packed, so its header is real)."""
    mav = MAV.MAVLink(None, sysid, compid)
    msg = MAV.MAVLink_heartbeat_message(2, 3, 0, 0, 3, 3)
    data = msg.pack(mav)
    parser = MAV.MAVLink(None)
    return parser.parse_char(data)


def test_first_source_binds_and_duplicates_are_dropped_and_reported_once() -> None:
    router: Router[str] = Router(rebind_after_s=3.0)
    assert router.accept("A", frame(5), 0.0)
    assert router.source_of(5) == "A"
    for k in range(20):
        assert not router.accept("B", frame(5), 0.1 + 0.1 * k)
        assert router.accept("A", frame(5), 0.15 + 0.1 * k)
    events = router.drain_events()
    assert [e.kind for e in events] == [RouteEventKind.NEW, RouteEventKind.DUPLICATE]
    assert "duplicate system id 5/1 from B (bound to A)" in events[1].describe()
    assert router.duplicates == 20
    assert router.source_of(5) == "A"


def test_other_components_and_systems_are_separate_routes() -> None:
    router: Router[str] = Router()
    assert router.accept("A", frame(5, 1), 0.0)
    assert router.accept("B", frame(5, 154), 0.0)  # a camera with its own link
    assert router.accept("B", frame(6, 1), 0.0)
    assert router.source_of(5, 154) == "B"
    assert router.source_of(6) == "B"
    assert len(router) == 3


def test_silent_source_loses_its_id_to_a_new_one() -> None:
    router: Router[str] = Router(rebind_after_s=3.0)
    router.accept("A", frame(7), 0.0)
    assert not router.accept("B", frame(7), 2.9)
    assert router.accept("B", frame(7), 3.1)
    assert router.source_of(7) == "B"
    kinds = [e.kind for e in router.drain_events()]
    assert kinds == [RouteEventKind.NEW, RouteEventKind.DUPLICATE, RouteEventKind.MOVED]
    assert not router.accept("A", frame(7), 3.2)  # the old source is now the duplicate


def test_forget_source_and_bounded_table() -> None:
    router: Router[str] = Router(max_routes=2)
    router.accept("A", frame(1), 0.0)
    router.accept("A", frame(2), 0.0)
    assert not router.accept("A", frame(3), 0.0)
    assert router.dropped_no_room == 1
    assert sorted(router.forget_source("A")) == [(1, 1), (2, 1)]
    assert router.accept("C", frame(3), 0.1)
