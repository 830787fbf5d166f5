"""What the central service and the agents share about vehicles: frames, fleet, position tracks,
autopilot strategies, lifecycles, the network, control rules, the live run folder, events and
the asyncio adapter skeleton."""
