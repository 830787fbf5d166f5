"""`density FILE` through every way an operator has: the bus (`bus-command density --file`) to
the central service's bridge and to an agent, the console's message parser; sans-I/O, with the
bus's query stand-in of `bench.fuzz_command` (the flight itself is `test_live_density`)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pytest

from bench.fuzz_command import SCENARIO, FakeQuery, Twins
from groundstation.config.live import load_live
from groundstation.console.stream import MessageError, parse_message
from groundstation.coverage.engine import evaluate
from protocols.bus import keys

NEW = """[density]
kind = "gaussian_mixture"
means = [[0.3, 0.4]]
covariances = [[[0.15, 0.0], [0.0, 0.15]]]
weights = [1.0]
"""


def _twins() -> Twins:
    async def make() -> Twins:
        return Twins(load_live(SCENARIO))

    return asyncio.run(make())


def test_the_bus_changes_the_density_of_the_service_and_of_an_agent(tmp_path: Path) -> None:
    clue = tmp_path / "clue.toml"
    clue.write_text(NEW)
    twins = _twins()
    service, agent = twins.services[0], twins.agents[0]
    key = keys.command_key("fuzz", "density")
    before = (service.h_max, agent.h_max)
    for handler, target in ((twins.bridge._on_query, service), (agent._on_query, agent)):
        query = FakeQuery(key, json.dumps({"file": str(clue)}).encode())
        handler(query)
        assert query.errors == []
        answer = json.loads(query.replies[0])["answer"]
        assert answer.startswith(f"ok: density {clue}: H_max ")
        assert target.density_version == 1
    new_h_max = evaluate(agent.controller.problem, np.zeros((0, 3))).H_max
    assert service.h_max == agent.h_max == pytest.approx(new_h_max)
    assert new_h_max != pytest.approx(before[0])
    assert service.loop.problem.density is not None
    assert any("replaces the density (version 1)" in text for _, text in agent.events)


@pytest.mark.parametrize("payload", [b"", b'{"sysid": 3}', b'{"file": ""}', b'{"file": 3}',
                                     b'{"file": "a.toml", "sysid": 3}'])  # fmt: skip
def test_a_density_query_without_exactly_a_file_name_gets_an_error(payload: bytes) -> None:
    twins = _twins()
    key = keys.command_key("fuzz", "density")
    for handler in (twins.bridge._on_query, twins.agents[0]._on_query):
        query = FakeQuery(key, payload)
        handler(query)
        assert query.replies == []
        assert "density needs the payload" in query.errors[0]
    assert twins.services[0].density_version == 0


def test_a_file_that_does_not_load_changes_nothing(tmp_path: Path) -> None:
    twins = _twins()
    service = twins.services[0]
    problem = service.loop.problem
    answer = service.operator(f"density {tmp_path / 'nowhere.geojson'}")
    assert answer.startswith("error: density ")
    assert "refused, the mission goes on unchanged" in answer
    assert service.loop.problem is problem
    assert service.density_version == 0
    assert service.operator("density").startswith("error: density takes a file")


def test_the_console_passes_density_with_its_file() -> None:
    msg = parse_message('{"type": "command", "command": "density clue.toml"}')
    assert msg == {"type": "command", "command": "density clue.toml"}
    with pytest.raises(MessageError):
        parse_message('{"type": "command", "command": "densities clue.toml"}')
