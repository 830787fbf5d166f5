"""A ground station for MAVLink multicopter swarms that fly probabilistic coverage under CBF safety.

Layers (imports point down only; `make lint` checks them with import-linter's contracts in
pyproject.toml):

- `commands` and `cli`: the `groundstation` command, one module per subcommand;
- `console`: the operator console in a browser (HTTP and WebSocket server, the page, and its
  sources: the live service, a recorded run, the agents' bus);
- `live`: the central service (supervisor, control loop, service, live table, figures,
  separation from a run's telemetry log, and the optional bus bridge);
- `agent`: one process per vehicle on the Zenoh bus;
- `vehicles`: what both live adapters share: frames, fleet, position tracks, autopilot
  strategies, vehicle lifecycles, the vehicles' network, control rules, the run folder, typed
  events and the adapter skeleton (clock, links, heartbeat, tick schedule, event draining);
- `offline`: simulate, the offline run folder, figures;
- `coverage` (the paper's math), `safety` (the CBF filters), `config` (scenario, mission, agent
  and bus-key tables): pure cores, numpy in, numpy out;
- below them, `protocols` (MAVLink and Zenoh wire formats, link faults, TOML table checks, the
  scaled clock).
  `sim_vehicle` (the emulator) imports `protocols` only; `commands.demo` alone embeds it.

Data flow of the live service, one way: telemetry frames -> `protocols.mavlink` (framing,
routing) -> `vehicles.network` (router, fleet: validated state in the mission frame) ->
`live.supervisor` (lifecycles, swarm phase) and `live.loop` (coverage -> safety filter -> NED m/s)
-> `vehicles.network` -> links. After each tick the adapter only flags `ticked`; the console
builds its frames from the state on its own task. The agent runs the same chain for its own
vehicle with `agent.controller` (eq. 13 from its neighbours' bus states) in place of the loop.
The cores queue typed events (`vehicles.events`); the adapter (`vehicles.adapter`) drains them
in one place.
"""
