"""Run every benchmark in turn (`make bench`), each in its own process with its defaults.

python -m bench                      # all of them: over an hour, most of it the fuzz campaigns
python -m bench coverage_bench ...   # only the named ones
"""

from __future__ import annotations

import subprocess
import sys
import time

BENCHMARKS = (
    "coverage_bench",
    "polygon_bench",
    "safety_bench",
    "sim_vehicle_bench",
    "live_ingest",
    "live_loop",
    "launch_check",
    "bus_bench",
    "agent_ingest",
    "eval_cli",
    "fuzz",
    "fuzz_signing",
)


def main() -> int:
    names = sys.argv[1:] or list(BENCHMARKS)
    unknown = sorted(set(names) - set(BENCHMARKS))
    if unknown:
        print(f"error: unknown benchmark {unknown[0]!r}; one of {', '.join(BENCHMARKS)}")
        return 2
    failed = []
    for name in names:
        print(f"\n=== bench.{name}", flush=True)
        start = time.monotonic()
        if subprocess.call([sys.executable, "-m", f"bench.{name}"]) != 0:
            failed.append(name)
        print(f"=== bench.{name}: {time.monotonic() - start:.0f} s", flush=True)
    if failed:
        print(f"failed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
