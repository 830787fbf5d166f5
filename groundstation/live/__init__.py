"""The central live service: supervisor, control loop, the asyncio service, the live table and
figures, the foreground runner for `run` and `demo`, separation from a run's telemetry log, and
the optional bus bridge."""
