"""What every fuzz target shares: mutations of valid frames, signed frames with a garbage
signature, random byte strings, the process's RSS."""

from __future__ import annotations

import resource

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

MAV = mavlink2
_SIGNATURE_LEN = 13  # link id, 6-byte timestamp, 6-byte signature
_SIGNING_KEY = bytes(range(32))


def rss_mb() -> float:
    """Peak resident set size of this process so far, MB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def random_bytes(rng: np.random.Generator, max_len: int = 300) -> bytes:
    return rng.integers(0, 256, int(rng.integers(1, max_len)), dtype=np.uint8).tobytes()


def mutated(rng: np.random.Generator, data: bytes) -> bytes:
    """``data`` damaged in one way: bit flips, truncation, a length byte that lies, the v1/v2
    marker swapped, or a signature block claimed (flag set) and garbage (CRC now wrong). Never
    ``data`` itself (flips that cancel, a length byte set to its own value): that would be a
    replay of a valid frame, not bad input."""
    while True:
        out = _mutated(rng, data)
        if out != data:
            return out


def _mutated(rng: np.random.Generator, data: bytes) -> bytes:
    b = bytearray(data)
    kind = int(rng.integers(5))
    if kind == 4 and not (b[0] == MAV.PROTOCOL_MARKER_V2 and len(b) > 2):
        kind = 0  # only a MAVLink 2 frame has a signature flag to claim
    if kind == 0:
        for _ in range(int(rng.integers(1, 4))):
            k = int(rng.integers(len(b)))
            b[k] ^= 1 << int(rng.integers(8))
    elif kind == 1:
        b = b[: int(rng.integers(1, len(b)))]
    elif kind == 2 and len(b) > 1:
        b[1] = int(rng.integers(256))  # the length field lies
    elif kind == 3:
        b[0] = MAV.PROTOCOL_MARKER_V1 if b[0] == MAV.PROTOCOL_MARKER_V2 else MAV.PROTOCOL_MARKER_V2
    else:
        b[2] ^= MAV.MAVLINK_IFLAG_SIGNED  # claims a signature (or drops one) ...
        b += rng.integers(0, 256, _SIGNATURE_LEN, dtype=np.uint8).tobytes()  # ... that is garbage
    return bytes(b)


class SignedPacker:
    """Packs CRC-valid MAVLink 2 frames with the signed flag whose signature block is garbage
    (the CRC does not cover it): what a receiver without the key cannot tell from a signed
    frame, and one with the key must refuse."""

    def __init__(self, sysid: int, compid: int) -> None:
        self._mav = MAV.MAVLink(None, sysid, compid)
        self._mav.signing.secret_key = _SIGNING_KEY
        self._mav.signing.sign_outgoing = True
        self._mav.signing.link_id = 0

    def pack(self, msg: MAV.MAVLink_message, rng: np.random.Generator) -> bytes:
        data = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) & 0xFF
        garbage = rng.integers(0, 256, _SIGNATURE_LEN, dtype=np.uint8).tobytes()
        return data[:-_SIGNATURE_LEN] + garbage
