"""Type stubs of the native module (rust/py): every function, class and constant it exports,
with every argument and its default. Checked against the built module by
``python -m mypy.stubtest drumrheo._core`` (tests/test_imports.py runs it when mypy is installed).

Use the wrappers: `drumrheo.config`, `drumrheo.sim.engine`, `drumrheo.sim.runner` (the engine),
`drumrheo.fields.native` (the analysis' field kernel) and `drumrheo.fields.lagrangian` (its
Lagrangian pass); this layer is thin on purpose.
"""

import os
from collections.abc import Callable, Sequence
from typing import Any, final

import numpy as np

# every name rust/py/src/lib.rs `_core` adds to the module
__all__ = [
    "SCHEMA_VERSION",
    "World",
    "__version__",
    "affine_fits",
    "campaign_identity",
    "checkpoint_progress",
    "column_codecs",
    "config_to_toml",
    "field_sums",
    "lagrangian_sums",
    "preset_json",
    "preset_names",
    "resolve_config_json",
    "resolve_config_toml",
    "run_protocol",
    "run_seed",
    "steps_per_frame",
    "surface_sums",
]

__version__: str
SCHEMA_VERSION: int

# --- configuration (rust/py/src/config.rs) ------------------------------------------------------

def resolve_config_json(text: str) -> str: ...
def resolve_config_toml(text: str) -> str: ...
def preset_json(name: str) -> str: ...
def preset_names() -> list[str]: ...
def config_to_toml(json: str) -> str: ...
def steps_per_frame(json: str, rpm: float) -> int: ...
def run_seed(base: int, rpm: float, run: int) -> int: ...
def campaign_identity(json: str) -> str: ...

# --- one drum stepped from Python ----------------------------------------------------------------

@final
class World:
    @staticmethod
    def from_config(json: str, seed: int) -> World: ...
    @staticmethod
    def restore(data: bytes, config_json: str | None) -> World: ...
    def save(self) -> bytes: ...
    def settle(self) -> tuple[int, float, float, bool]: ...
    def advance(self, n: int, chunk: int = 200) -> None: ...
    def set_rpm(self, rpm: float) -> None: ...
    @property
    def drum_omega(self) -> float: ...
    @property
    def step(self) -> int: ...
    @property
    def time(self) -> float: ...
    @property
    def n_grains(self) -> int: ...
    @property
    def unconverged_steps(self) -> int: ...
    def surface_angle_deg(self) -> float: ...
    def stats(self) -> dict[str, Any]: ...
    def grains(self) -> dict[str, np.ndarray]: ...
    def contacts(self) -> dict[str, np.ndarray]: ...

# --- one run of the protocol (rust/py/src/run.rs) ------------------------------------------------

def run_protocol(
    config_json: str,
    rpm: float,
    run: int,
    seed: int,
    *,
    label: str,
    grains_dir: str | os.PathLike[str],
    contacts_dir: str | os.PathLike[str],
    stats_dir: str | os.PathLike[str],
    checkpoint: str | os.PathLike[str],
    threads: int = 1,
    contacts: bool = False,
    progress: Callable[[dict[str, Any]], Any] | None = None,
    progress_s: float = 0.25,
    branch_from: str | os.PathLike[str] | None = None,
) -> dict[str, Any]: ...
def checkpoint_progress(path: str | os.PathLike[str]) -> dict[str, Any]: ...

# --- the analysis' accumulate kernel (rust/fields/src/field_sums.rs) ------------------------------
# Both return numpy arrays by name, and "timing": {"decode_s", "kernel_s", "items"} (CPU seconds
# reading and decoding Parquet, in the row kernel; work items).

def column_codecs(path: str | os.PathLike[str]) -> list[str]: ...
def surface_sums(
    paths: Sequence[str | os.PathLike[str]],
    runs: Sequence[int],
    mean_diameter: float,
    threads: int = 0,
) -> dict[str, Any]: ...
def field_sums(
    paths: Sequence[str | os.PathLike[str]],
    runs: Sequence[int],
    mean_diameter: float,
    omega: float,
    e_x: tuple[float, float],
    e_z: tuple[float, float],
    cell: float,
    exact: bool = True,
    threads: int = 0,
) -> dict[str, Any]: ...


# --- the Lagrangian pass (rust/py/src/lagrangian.rs, rust/fields/src/lagrangian) ------------------
# affine_fits: "f_xx", "f_xy", "f_yx", "f_yy", "d2min" (NaN without a fit), "neighbours" (int64),
# "ok" (bool), per grain. lagrangian_sums: "run", "ix", "iz", "n_l", "s_l", "n_d", "s_d" per touched
# cell of every run, "rows_run", "rows" (grain-rows read per run).

def affine_fits(
    p0: np.ndarray,
    p1: np.ndarray,
    cutoff: float,
    min_neighbours: int = 3,
    threads: int = 0,
) -> dict[str, np.ndarray]: ...
def lagrangian_sums(
    runs: Sequence[int],
    files: Sequence[Sequence[str | os.PathLike[str]]],
    windows: Sequence[int],
    mean_diameter: float,
    e_x: tuple[float, float],
    e_z: tuple[float, float],
    cell: float,
    half: int,
    factor: float,
    cutoff: float,
    min_neighbours: int = 3,
    threads: int = 0,
) -> dict[str, np.ndarray]: ...
