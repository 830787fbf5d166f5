"""Decentralised mode: one agent per vehicle over the Zenoh bus.

- `neighbours`: the states heard from the other vehicles, sans-I/O (boot ids, sequence numbers,
  ages, margins);
- `controller`: one vehicle's velocity from its neighbours only (coverage, then eq. 13);
- `coordinator`: one vehicle's lifecycle and the team's phases, agreed through the bus;
- `runtime`: the asyncio adapter (MAVLink link to the vehicle, Zenoh session).
"""
