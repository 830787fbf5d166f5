"""Fuzz campaign on the signed receive path: mutated, replayed and forged frames into a
`FrameParser` whose link requires signatures (seeded generators, not coverage-guided).

    python -m bench.fuzz_signing [--inputs 1000000] [--seed 1]

A vehicle's genuine signed stream is interleaved with inputs made from it: bit flips anywhere
(header, payload, CRC, link id, timestamp, signature), truncations, exact replays of earlier
frames, replays through another link of the process, frames signed with another key, the
signature stripped (unsigned), MAVLink 1 copies, far-future timestamps under another key, and
random bytes. The property: every frame accepted is a genuine frame, accepted once, in the
order it was sent; none of the others is. Reported: inputs/s, uncaught exceptions, frames
wrongly accepted, genuine frames refused, the parsers' counters, RSS before and after.
"""

from __future__ import annotations

import argparse
import resource
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import FrameParser, LinkCounters, Packer
from protocols.mavlink.signing import Channel, LinkSigner, timestamp_at

MAV = mavlink2
KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _packer(key: bytes | None, sysid: int, stamp: int, link_id: int = 0) -> Packer:
    channel = None
    if key is not None:
        channel = Channel.new(key, link_id=link_id, accept_unsigned=lambda _i: False,
                              streams={}, timestamp=stamp)  # fmt: skip
    return Packer(sysid, 1, signing=channel)


def _messages(rng: np.random.Generator, k: int) -> mavlink2.MAVLink_message:
    kind = k % 3
    if kind == 0:
        return MAV.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3)
    if kind == 1:
        x, y, z = (float(v) for v in rng.normal(0, 50, 3))
        return MAV.MAVLink_local_position_ned_message(k, x, y, z, 0.1, 0.0, 0.0)
    return MAV.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190)


@dataclass
class Result:
    inputs: int = 0
    uncaught: int = 0
    wrongly_accepted: int = 0
    genuine_refused: int = 0
    genuine_sent: int = 0
    counters: LinkCounters = field(default_factory=LinkCounters)
    seconds: float = 0.0


def campaign(inputs: int, seed: int) -> Result:
    rng = np.random.default_rng(seed)
    now_ts = timestamp_at(time.time())
    signer = LinkSigner(KEY, require=True, timestamp=now_ts)
    parsers = [FrameParser(datagram=True, signing=signer.channel()) for _ in range(2)]
    genuine = _packer(KEY, 3, now_ts + 1000)
    forger = _packer(OTHER, 3, now_ts + 10**12)
    unsigned = Packer(3, 1)
    unsigned_v1 = Packer(3, 1, mavlink_version=1)
    sent: list[bytes] = []  # every genuine frame, in order
    accepted: set[bytes] = set()
    result = Result()
    t0 = time.perf_counter()
    for k in range(inputs):
        msg = _messages(rng, k)
        if not sent or rng.random() < 0.2:  # the vehicle's next genuine frame
            frame = genuine.pack(msg)
            assert frame is not None
            sent.append(frame)
            result.genuine_sent += 1
            data, is_genuine = frame, True
        else:
            data, is_genuine = _bad(rng, sent, forger, unsigned, unsigned_v1, msg), False
        parser = parsers[0] if is_genuine or rng.random() < 0.7 else parsers[1]
        try:
            out = parser.feed(data, k * 1e-3)
        except Exception:  # the campaign counts anything that escapes
            result.uncaught += 1
            continue
        got = [bytes(m.get_msgbuf()) for m in out]
        for buf in got:
            if buf in accepted or buf not in sent[-50:]:
                result.wrongly_accepted += 1
            accepted.add(buf)
        if is_genuine and data not in got:
            result.genuine_refused += 1
        if len(sent) > 4096:  # bounded, so RSS measures the parser, not this loop
            for buf in sent[:2048]:
                accepted.discard(buf)
            del sent[:2048]
    result.seconds = time.perf_counter() - t0
    result.inputs = inputs
    for p in parsers:
        result.counters.add(p.counters)
    return result


def _bad(rng, sent, forger, unsigned, unsigned_v1, msg) -> bytes:
    kind = int(rng.integers(9))
    old = sent[int(rng.integers(max(0, len(sent) - 50), len(sent)))]
    if kind == 0:  # flip a bit anywhere in a genuine frame
        buf = bytearray(old)
        buf[int(rng.integers(len(buf)))] ^= 1 << int(rng.integers(8))
        return bytes(buf)
    if kind == 1:  # flip a bit in the link id, timestamp or signature
        buf = bytearray(old)
        buf[len(buf) - 13 + int(rng.integers(13))] ^= 1 << int(rng.integers(8))
        return bytes(buf)
    if kind == 2:  # cut short
        return old[: int(rng.integers(1, len(old)))]
    if kind == 3:  # replayed as it was
        return old
    if kind == 4:  # another key, a far-future timestamp
        return forger.pack(msg) or b""
    if kind == 5:  # the signature stripped: incompat flag cleared, 13 bytes dropped
        buf = bytearray(old[:-13])
        buf[2] &= ~MAV.MAVLINK_IFLAG_SIGNED
        return bytes(buf)
    if kind == 6:
        return unsigned.pack(msg) or b""
    if kind == 7:
        return unsigned_v1.pack(MAV.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3)) or b""
    return rng.bytes(int(rng.integers(1, 300)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--inputs", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    before = rss_mb()
    r = campaign(args.inputs, args.seed)
    print(f"signed receive path: {r.inputs} inputs in {r.seconds:.1f} s "
          f"({r.inputs / r.seconds:,.0f}/s), seed {args.seed}")  # fmt: skip
    print(f"uncaught {r.uncaught}, wrongly accepted {r.wrongly_accepted}, genuine refused "
          f"{r.genuine_refused} of {r.genuine_sent}")  # fmt: skip
    print("counters:", {k: v for k, v in r.counters.as_dict().items() if v})
    print(f"RSS {before:.0f} -> {rss_mb():.0f} MB")


if __name__ == "__main__":
    main()
