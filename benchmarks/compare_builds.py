"""Two or more builds of the engine bench compared in one run, as issue 11's targets are stated.

    python benchmarks/compare_builds.py --run NAME=COMMAND --run NAME=COMMAND [...]
        [--rounds 8] [--side-by-side] [--cwd rust/run] -- BENCH ARGS...

Each COMMAND is an engine bench binary with its own options (``cargo bench --bench engine
--no-run`` builds one: ``target/release/deps/engine-<hash>``; copy it aside before rebuilding),
and BENCH ARGS are given to every one, for example::

    python benchmarks/compare_builds.py --side-by-side \\
        --run plain="/tmp/engine-base --chebyshev 0" --run new=/tmp/engine-new \\
        -- lmgc --spinup 2 --steps 100 --threads 1

Machines of this kind drift in speed by tens of per cent over minutes, so a ratio is only worth
something between runs made at the same moment. Two ways:

- alternated (the default): each round runs the commands one after the other, in the given
  order; the figure of a command is the median over rounds of its wall seconds per simulated
  second set against the first command's in the same round (the first's time over its own:
  how many times faster it ran);
- ``--side-by-side``: two commands at once, each on its own CPU (``taskset``-style affinity),
  the CPUs swapped every round, so both see the same state of the machine; for one-thread runs on
  a machine whose CPUs are separate cores (two one-thread runs side by side were measured not to
  slow each other on the 2-vCPU machines of benchmarks/README.md).

Printed: every round's figures, then per command the median, and the median, quartiles and range
of its per-round speed-up over the first command (the first's time over its own, round by
round). Exit status 1 if a run fails or prints no figure.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import statistics
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

FIGURE = re.compile(r"^wall seconds per simulated second\s*:\s*([0-9.eE+-]+)\s*$", re.MULTILINE)
ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Run:
    name: str
    argv: list[str]


class CompareError(Exception):
    """A run failed or printed no figure: the message says which and why, in one line."""


def parse_run(text: str) -> Run:
    name, sep, command = text.partition("=")
    if not sep or not name or not command.strip():
        raise CompareError(f"--run {text!r}: expected NAME=COMMAND")
    return Run(name, shlex.split(command))


def figure(output: str, name: str) -> float:
    """The wall seconds per simulated second the bench printed."""
    found = FIGURE.findall(output)
    if not found:
        tail = output.strip().splitlines()[-1:] or ["no output"]
        raise CompareError(f"{name}: no 'wall seconds per simulated second' line ({tail[0]})")
    return float(found[-1])


def ratio_summary(first: Sequence[float], other: Sequence[float]) -> str:
    """Median, quartiles and range over the rounds of first[k] / other[k]: how many times
    faster the other command was than the first in round k."""
    ratios = [a / b for a, b in zip(first, other, strict=True)]
    text = f"median {statistics.median(ratios):.3f}"
    if len(ratios) >= 4:
        q1, _, q3 = statistics.quantiles(ratios, n=4)
        text += f", quartiles {q1:.3f} / {q3:.3f}"
    return text + f", range {min(ratios):.3f}–{max(ratios):.3f}"


def _start(run: Run, args: Sequence[str], cwd: Path, cpu: int | None) -> subprocess.Popen[str]:
    def pin() -> None:
        if cpu is not None:
            os.sched_setaffinity(0, {cpu})

    return subprocess.Popen(
        [*run.argv, *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True, preexec_fn=pin if cpu is not None else None,
    )


def _finish(proc: subprocess.Popen[str], run: Run) -> float:
    output, _ = proc.communicate()
    if proc.returncode != 0:
        last = output.strip().splitlines()[-1:] or ["no output"]
        raise CompareError(f"{run.name}: exit status {proc.returncode} ({last[0]})")
    return figure(output, run.name)


def measure(runs: Sequence[Run], args: Sequence[str], rounds: int, side_by_side: bool,
            cwd: Path) -> list[list[float]]:
    """figures[k][r]: run k's figure in round r."""
    figures: list[list[float]] = [[] for _ in runs]
    cpus = sorted(os.sched_getaffinity(0))
    for r in range(rounds):
        if side_by_side:
            order = [0, 1] if r % 2 == 0 else [1, 0]
            procs = [_start(run, args, cwd, cpus[order[k]]) for k, run in enumerate(runs)]
            values = [_finish(p, run) for p, run in zip(procs, runs, strict=True)]
        else:
            values = [_finish(_start(run, args, cwd, None), run) for run in runs]
        for k, v in enumerate(values):
            figures[k].append(v)
        print(f"round {r + 1}: " + "  ".join(f"{run.name} {v:.1f}" for run, v in
                                             zip(runs, values, strict=True)), flush=True)
    return figures


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    bench_args: list[str] = []
    if "--" in argv:
        cut = argv.index("--")
        argv, bench_args = argv[:cut], argv[cut + 1:]
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", action="append", default=[], metavar="NAME=COMMAND",
                   help="a bench command (repeat; the first is the reference)")
    p.add_argument("--rounds", type=int, default=8)
    p.add_argument("--side-by-side", action="store_true",
                   help="two commands at once, one per CPU, swapped every round")
    p.add_argument("--cwd", type=Path, default=ROOT / "rust" / "run",
                   help="where the bench runs (its cached states are under benchmarks/out)")
    a = p.parse_args(argv)
    try:
        runs = [parse_run(r) for r in a.run]
        if len(runs) < 2:
            raise CompareError(f"--run: give at least 2 commands, got {len(runs)}")
        if a.rounds < 1:
            raise CompareError(f"--rounds: must be at least 1, got {a.rounds}")
        if a.side_by_side and len(runs) != 2:
            raise CompareError(f"--side-by-side: needs exactly 2 commands, got {len(runs)}")
        if a.side_by_side and len(os.sched_getaffinity(0)) < 2:
            raise CompareError("--side-by-side: needs 2 CPUs, this process may use 1")
        figures = measure(runs, bench_args, a.rounds, a.side_by_side, a.cwd)
    except (CompareError, OSError) as e:
        print(f"compare_builds: {e}", file=sys.stderr)
        return 1
    mode = "side by side" if a.side_by_side else "alternated"
    print(f"{a.rounds} rounds, {mode}; wall s per simulated s, and speed-ups over "
          f"{runs[0].name} round by round")
    for run, values in zip(runs, figures, strict=True):
        line = f"  {run.name}: median {statistics.median(values):.2f}"
        if run is not runs[0]:
            line += f"; faster than {runs[0].name}: " + ratio_summary(figures[0], values)
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
