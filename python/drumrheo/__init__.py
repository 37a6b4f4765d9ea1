"""drumrheo: NSCD simulation of a half-filled rotating drum of disks, per-grain Parquet records,
and grain-scale tests of the mu(I) rheology.

The engine-facing names are imported lazily so that the analysis (which reads Parquet only) and
the CLI start fast and work on data from any engine that writes the schema.
"""

from __future__ import annotations

from drumrheo._lazy import lazy_getattr
from drumrheo.errors import (
    ConfigError,
    DatasetError,
    DrumrheoError,
    Interrupted,
    SimulationError,
)

__version__ = "0.1.0"

_LAZY = {
    "Simulation": "drumrheo.sim.engine",
    "load_config": "drumrheo.config",
    "preset_names": "drumrheo.config",
    "simulate": "drumrheo.sim.ensemble",
    "open_dataset": "drumrheo.data.dataset",
    "dataset_info": "drumrheo.data.info",
    "grain_scale_fields": "drumrheo.fields.grain_scale",
    "analyze": "drumrheo.analysis",
    "render_figures": "drumrheo.report.render",
    "reproduce": "drumrheo.sim.campaign",
}

__all__ = [
    "ConfigError",
    "DatasetError",
    "DrumrheoError",
    "Interrupted",
    "SimulationError",
    "__version__",
    *_LAZY,
]


__getattr__ = lazy_getattr(__name__, _LAZY)
