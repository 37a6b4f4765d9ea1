"""A script of benchmarks/ imported as a module, for the tests of its pieces."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType


def benchmark_script(name: str) -> ModuleType:
    """``benchmarks/<name>.py`` (not a package: the scripts run from a clone, not installed)."""
    spec = importlib.util.spec_from_file_location(
        name, Path(__file__).parents[1] / "benchmarks" / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
