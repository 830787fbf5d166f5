"""`groundstation eval` at scale: the whole command for N robots, less its cost for 5.

The scenario is `scenarios/paper.toml` with N robots on a grid over the domain at z = 0.3 and the
decentralised filter (d_safe 0.05, below the grid's spacing). The command runs as a process
(`groundstation eval FILE`, stdout to a pipe), N = 5 and N = 1024 alternating, and the median
wall times are compared: Python's start-up and the imports cancel out, what is left is TOML
load + engine + filter + JSON. A breakdown of those stages is then timed in this process.

    python -m bench.eval_cli [--robots 1024] [--repeats 15]

Target: the command for 1024 robots less its cost for 5, ≤ 100 ms.
"""

from __future__ import annotations

import argparse
import io
import shutil
import subprocess
import sys
import tempfile
import time
from contextlib import redirect_stdout
from pathlib import Path

import numpy as np

from groundstation.cli import main as cli_main
from groundstation.commands.eval import report, to_json
from groundstation.config.scenario import load_scenario
from groundstation.coverage.engine import evaluate
from groundstation.safety import SafetyFilter

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"
TARGET_MS = 100.0


def scenario_text(n: int) -> str:
    """paper.toml's domain, density and sensing with ``n`` robots on a grid, filter on."""
    text = PAPER.read_text()
    head = text[: text.index("[safety]")]  # the robots follow [safety]
    cols = int(np.ceil(np.sqrt(n * 1.6)))
    rows = int(np.ceil(n / cols))
    xs = np.linspace(-1.55, 1.55, cols)
    ys = np.linspace(-0.95, 0.95, rows)
    grid = [(x, y) for y in ys for x in xs][:n]
    lines = [head.rstrip(), "", "[safety]", 'mode = "decentralized"', "d_safe = 0.05", ""]
    for x, y in grid:
        lines += ["[[robots]]", f"position = [{x:.6f}, {y:.6f}, 0.3]"]
    return "\n".join(lines) + "\n"


def _command() -> list[str]:
    exe = shutil.which("groundstation", path=str(Path(sys.executable).parent))
    return [exe] if exe else [sys.executable, "-m", "groundstation.cli"]


def command_ms(path: Path) -> float:
    start = time.perf_counter()
    subprocess.run([*_command(), "eval", str(path)], check=True, stdout=subprocess.PIPE)
    return 1e3 * (time.perf_counter() - start)


def stages_ms(path: Path, repeats: int) -> dict[str, float]:
    """Median in-process time of each stage of the command."""
    times: dict[str, list[float]] = {"load": [], "engine": [], "filter": [], "json": [], "all": []}
    for _ in range(repeats):
        t0 = time.perf_counter()
        scenario = load_scenario(path)
        t1 = time.perf_counter()
        problem, positions = scenario.problem, scenario.positions
        state = evaluate(problem, positions)
        t2 = time.perf_counter()
        safety = SafetyFilter(scenario.safety, problem.domain).filter(
            positions, state.u_nominal, problem.radius(positions[:, 2])
        )
        t3 = time.perf_counter()
        to_json(report(positions, state, safety))
        t4 = time.perf_counter()
        with redirect_stdout(io.StringIO()):
            cli_main(["eval", str(path)])
        t5 = time.perf_counter()
        for name, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
            times[name].append(1e3 * dt)
    return {name: float(np.median(v)) for name, v in times.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        small, large = Path(tmp) / "n5.toml", Path(tmp) / f"n{args.robots}.toml"
        small.write_text(scenario_text(5))
        large.write_text(scenario_text(args.robots))
        command_ms(small)  # warm the file cache
        runs: dict[Path, list[float]] = {small: [], large: []}
        for _ in range(args.repeats):
            for path in (small, large):
                runs[path].append(command_ms(path))
        t_small, t_large = (float(np.median(runs[p])) for p in (small, large))
        extra = t_large - t_small
        verdict = "met" if extra <= TARGET_MS else "MISSED"
        print(f"groundstation eval, median of {args.repeats} processes: N = 5 {t_small:.0f} ms, "
              f"N = {args.robots} {t_large:.0f} ms; difference {extra:.0f} ms "
              f"(target ≤ {TARGET_MS:.0f} ms: {verdict})")  # fmt: skip
        for n, path in ((5, small), (args.robots, large)):
            s = stages_ms(path, args.repeats)
            print(f"in process, N = {n}: " + ", ".join(f"{k} {v:.1f} ms" for k, v in s.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
