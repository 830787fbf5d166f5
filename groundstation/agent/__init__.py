"""Decentralised mode: one agent per vehicle over the Zenoh bus (issue 6).

- `config`: the `[mission.agent]` staleness rules;
- `keyspace`: the mission's name and cell size on the bus;
- `neighbours`: the states heard from the other vehicles, sans-I/O (boot ids, sequence numbers,
  ages, margins);
- `controller`: one vehicle's velocity from its neighbours only (coverage, then eq. 13);
- `coordinator`: one vehicle's lifecycle and the team's phases, agreed through the bus;
- `runtime`: the asyncio adapter (MAVLink link to the vehicle, Zenoh session);
- `bridge`: the central service's optional bus component.
"""
