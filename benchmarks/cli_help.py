"""How fast every command answers ``--help``, side by side with a bare interpreter (``python -c pass``).

Each round runs ``python -c pass`` and then every console command of pyproject.toml's [project.scripts]
with ``--help``, as its console script does (``from <module> import main; sys.exit(main())``), each in a
fresh process; the order of the commands rotates per round so that a burst of load on a shared machine
does not always hit the same one. Reports the median wall time of each over the rounds, the extra time
over the bare interpreter, the median CPU time (user + system; less sensitive to other jobs than the wall
time, though a loaded machine still slows it through cache and memory contention), and the 1-minute load
average before and after (the machine's load shows in every number).

    PYTHONPATH=$PWD python benchmarks/cli_help.py --rounds 7
    PYTHONPATH=$PWD python benchmarks/cli_help.py --rounds 7 --commands limo-convert --before /tmp/old_tree

``--before`` also runs each command from another source tree (e.g. ``git archive <commit> | tar -x -C
/tmp/old_tree``) in the same rounds, so before and after share the machine's load.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def console_scripts() -> dict[str, str]:
    """``{command: "module:function"}`` from pyproject.toml."""
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def command_line(target: str | None) -> list[str]:
    if target is None:
        return [sys.executable, "-c", "pass"]
    module, function = target.split(":")
    return [
        sys.executable,
        "-c",
        f"import sys; from {module} import {function}; sys.exit({function}())",
        "--help",
    ]


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed(argv: list[str], source_tree: Path | None = None) -> tuple[float, float]:
    """``(wall s, CPU s)`` of one run of ``argv`` (importing the project from ``source_tree`` if given).

    It runs in the tree's folder: ``python -c`` puts the working directory first on ``sys.path``."""
    tree = ROOT if source_tree is None else source_tree
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cpu_start, start = _children_cpu_s(), time.perf_counter()
    done = subprocess.run(
        argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, check=False, env=env, cwd=tree
    )
    seconds, cpu = time.perf_counter() - start, _children_cpu_s() - cpu_start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv[-2:])} failed (exit {done.returncode}): {done.stderr[-2000:]}")
    return seconds, cpu


def cpu_flags() -> str:
    try:
        flags = next(
            line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags")
        )
    except (OSError, StopIteration):
        return "unknown"
    wanted = ("avx2", "avx512f", "avx512_bf16", "amx_tile")
    return ", ".join(f"{f} {'yes' if f in flags.split() else 'no'}" for f in wanted)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7, help="runs of each command (median reported)")
    parser.add_argument("--commands", nargs="*", default=None, help="only these commands (default: all)")
    parser.add_argument("--before", type=Path, default=None, help="also run them from this source tree")
    args = parser.parse_args()
    scripts = console_scripts()
    commands = [n for n in scripts if args.commands is None or n in args.commands]
    names = ["python -c pass", *commands]
    targets = {"python -c pass": None, **scripts}
    trees: dict[str, Path | None] = dict.fromkeys(names)
    if args.before is not None:
        for name in commands:
            targets[f"{name} (before)"] = scripts[name]
            trees[f"{name} (before)"] = args.before.resolve()
            names.append(f"{name} (before)")
    times: dict[str, list[float]] = {name: [] for name in names}
    cpu: dict[str, list[float]] = {name: [] for name in names}
    load_before = os.getloadavg()[0]
    for r in range(args.rounds):
        order = names[r % len(names) :] + names[: r % len(names)]
        for name in order:
            wall, used = timed(command_line(targets[name]), trees[name])
            times[name].append(wall)
            cpu[name].append(used)
    load_after = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} CPUs ({cpu_flags()}), Python {sys.version.split()[0]}")
    print(f"1-minute load average: {load_before:.2f} before, {load_after:.2f} after; {args.rounds} rounds")
    base = statistics.median(times["python -c pass"])
    print(
        f"{'command':30s} {'wall median s':>13s} {'min':>6s} {'max':>6s} {'over pass':>9s} {'CPU median s':>12s}"
    )
    for name in names:
        t = times[name]
        median = statistics.median(t)
        print(
            f"{name:30s} {median:13.3f} {min(t):6.2f} {max(t):6.2f} {median - base:9.3f} "
            f"{statistics.median(cpu[name]):12.3f}"
        )


if __name__ == "__main__":
    main()
