"""`groundstation eval` at scale: the whole command for N robots, less its cost for 5.

The scenario has N robots spread as in `bench.coverage_bench` (each disk overlaps about six
others) over the paper's two Gaussians, once with [safety] mode "off" (the speed, altitude and
fence limits only) and once "decentralized" (eq. 13). The command runs as a process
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

TARGET_MS = 100.0


def scenario_text(n: int, safety: str, neighbours: float = 6.0, seed: int = 0) -> str:
    """``n`` robots on a jittered grid over a domain sized so that each disk overlaps about
    ``neighbours`` others (as `bench.coverage_bench` spreads them), the paper's two Gaussians
    scaled to it, disks of radius z (θ = 45°), and the [safety] mode ``safety`` with every pair
    clear of d_safe ("off": the limits only)."""
    r = 0.3
    height = float(np.sqrt(n * np.pi * (2 * r) ** 2 / neighbours / 1.6))
    width = 1.6 * height
    cols = int(np.ceil(np.sqrt(n * 1.6)))
    rows = int(np.ceil(n / cols))
    step = min(width / cols, height / rows)
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    x = -width / 2 + (k % cols + 0.5) * (width / cols) + rng.uniform(-0.2, 0.2, n) * step
    y = -height / 2 + (k // cols + 0.5) * (height / rows) + rng.uniform(-0.2, 0.2, n) * step
    z = r * rng.uniform(0.8, 1.2, n)
    s = (0.3 * (width / 3.2) ** 2) ** 0.5  # the paper's σ² = 0.3 on a 3.2-wide domain, scaled
    lines = [
        "[domain]", f"x = [{-width / 2:.6f}, {width / 2:.6f}]",
        f"y = [{-height / 2:.6f}, {height / 2:.6f}]",
        "[density]", 'kind = "gaussian_mixture"',
        f"means = [[{width / 3.2:.6f}, 0.0], [{-width / 3.2:.6f}, 0.0]]",
        f"covariances = [[[{s * s:.6f}, 0.0], [0.0, {s * s:.6f}]], "
        f"[[{s * s:.6f}, 0.0], [0.0, {s * s:.6f}]]]",
        "weights = [0.5, 0.5]",
        "[sensing]", "half_angle_deg = 45.0", 'model = "inverse_square"',
        "[controller]", "gain = 1.0",
        "[safety]", f'mode = "{safety}"', f"d_safe = {0.4 * step:.6f}",
    ]  # fmt: skip
    for p in zip(x, y, z, strict=True):
        lines += ["[[robots]]", f"position = [{p[0]:.6f}, {p[1]:.6f}, {p[2]:.6f}]"]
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


def measure(n: int, safety: str, repeats: int, workdir: Path) -> None:
    small, large = workdir / f"n5-{safety}.toml", workdir / f"n{n}-{safety}.toml"
    small.write_text(scenario_text(5, safety))
    large.write_text(scenario_text(n, safety))
    command_ms(small)  # warm the file cache
    runs: dict[Path, list[float]] = {small: [], large: []}
    for _ in range(repeats):
        for path in (small, large):
            runs[path].append(command_ms(path))
    t_small, t_large = (float(np.median(runs[p])) for p in (small, large))
    extra = t_large - t_small
    verdict = "met" if extra <= TARGET_MS else "MISSED"
    print(f"safety {safety}: groundstation eval, median of {repeats} processes: N = 5 "
          f"{t_small:.0f} ms, N = {n} {t_large:.0f} ms; difference {extra:.0f} ms "
          f"(target ≤ {TARGET_MS:.0f} ms: {verdict})")  # fmt: skip
    for count, path in ((5, small), (n, large)):
        s = stages_ms(path, repeats)
        print(f"  in process, N = {count}: " + ", ".join(f"{k} {v:.1f} ms" for k, v in s.items()))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robots", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for safety in ("off", "decentralized"):
            measure(args.robots, safety, args.repeats, Path(tmp))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
