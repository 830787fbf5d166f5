"""Shared, sans-I/O MAVLink pieces (codec) and the thin asyncio transports that feed them."""
