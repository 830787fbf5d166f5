"""The central live service: supervisor, control loop, the asyncio service, the live table and
figures, the foreground runner for `run` and `demo`, and the optional bus bridge."""
