"""The path layout of a dataset (docs/dataset.md, "Layout"): the one place that spells it.

```
DIR/config.toml                                    resolved campaign config
DIR/<table>/rpm=<rpm>/run=<run>/part-<k>.parquet   table: grains, contacts, stats
DIR/checkpoints/rpm=<rpm>/run=<run>.ckpt           latest state of a run in progress
DIR/runs/rpm=<rpm>/run=<run>.json                  run manifest, "complete": true written last
DIR/results/                                       default output of `drumrheo analyze`
```

A speed is spelled ``f"{rpm:g}"`` (``6``, ``2.5``) in paths, in JSON keys (fits.json) and in
labels; `rpm_label` is that spelling, everywhere. The engine spells no dataset path: it is given
a run's directories and files (`run_paths`) and names only the parts inside a table directory
(``part-<k>.parquet``, `part_name`, which a test checks).
"""

from __future__ import annotations

import re
from pathlib import Path

from drumrheo.data.schemas import TABLES
from drumrheo.errors import DatasetError

CONFIG_NAME = "config.toml"
#: The lock file of `drumrheo.sim.runner.prepare_output` (several workers may call it at once).
CONFIG_LOCK_NAME = ".config.lock"
RUNS_DIR = "runs"
CHECKPOINTS_DIR = "checkpoints"
RESULTS_DIR = "results"
#: Every directory of a dataset besides config.toml and results.
DATASET_DIRS = (*TABLES, RUNS_DIR, CHECKPOINTS_DIR)

RPM_DIR = re.compile(r"^rpm=(.+)$")
RUN_DIR = re.compile(r"^run=(-?\d+)$")
RUN_JSON = re.compile(r"^run=(-?\d+)\.json$")
PART = re.compile(r"^part-(\d+)\.parquet$")


def rpm_label(rpm: float) -> str:
    """The spelling of a speed in paths, JSON keys and labels: ``f"{rpm:g}"`` (``6``, ``2.5``)."""
    return f"{rpm:g}"


def run_label(rpm: float, run: int) -> str:
    """``rpm=<rpm>/run=<run>``: a run's partition path, also how messages name a run."""
    return f"rpm={rpm_label(rpm)}/run={int(run)}"


def config_path(root: str | Path) -> Path:
    """``DIR/config.toml``."""
    return Path(root) / CONFIG_NAME


def run_dir(root: str | Path, table: str, rpm: float, run: int) -> Path:
    """``DIR/<table>/rpm=<rpm>/run=<run>``, the directory of a run's part files."""
    return Path(root) / table / run_label(rpm, run)


def part_name(k: int) -> str:
    """``part-<k>.parquet``."""
    return f"part-{int(k)}.parquet"


def part_index(name: str) -> int | None:
    """k of a ``part-<k>.parquet`` file name, None for any other name."""
    m = PART.match(name)
    return int(m.group(1)) if m else None


def run_of_part(path: str | Path) -> int:
    """The run of a part file ``…/run=<run>/part-<k>.parquet``."""
    m = RUN_DIR.match(Path(path).parent.name)
    if m is None:
        raise DatasetError(f"{path}: not under a run=<run> directory")
    return int(m.group(1))


def manifest_path(root: str | Path, rpm: float, run: int) -> Path:
    """``DIR/runs/rpm=<rpm>/run=<run>.json``."""
    return Path(root) / RUNS_DIR / f"rpm={rpm_label(rpm)}" / f"run={int(run)}.json"


def checkpoint_path(root: str | Path, rpm: float, run: int) -> Path:
    """``DIR/checkpoints/rpm=<rpm>/run=<run>.ckpt``."""
    return Path(root) / CHECKPOINTS_DIR / f"rpm={rpm_label(rpm)}" / f"run={int(run)}.ckpt"


def run_paths(root: str | Path, rpm: float, run: int) -> dict[str, Path]:
    """Every file and directory the engine writes for one run, by the names
    ``drumrheo._core.run_protocol`` takes: ``grains_dir``, ``contacts_dir``, ``stats_dir``
    (`run_dir` of each table) and ``checkpoint`` (`checkpoint_path`)."""
    return {
        "grains_dir": run_dir(root, "grains", rpm, run),
        "contacts_dir": run_dir(root, "contacts", rpm, run),
        "stats_dir": run_dir(root, "stats", rpm, run),
        "checkpoint": checkpoint_path(root, rpm, run),
    }


def results_path(root: str | Path) -> Path:
    """``DIR/results``, where `drumrheo analyze DIR` writes by default."""
    return Path(root) / RESULTS_DIR
