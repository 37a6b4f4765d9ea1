"""Campaign identity: which resolved configs may share one dataset directory.

The definition is the engine's, `campaign_identity` in rust/run/src/config/mod.rs (through
``drumrheo._core.campaign_identity``): the same function decides here whether a config fits
``DIR/config.toml`` (`drumrheo.sim.runner.prepare_output`) and, in the engine, whether a
checkpoint belongs to a run (it stores the identity and adds the run's rpm, run index, seed and
``contacts`` setting). Two resolved configs belong to one campaign when they are equal once it
has dropped

* ``drum.rpm`` and ``protocol.runs``: a campaign may grow (more speeds, more runs); the stored
  config becomes the union (`grow`: speeds in first-seen order, the larger run count), so
  existing runs stay valid and are skipped;
* ``solver.threads``, ``protocol.checkpoint_s`` and ``preset``: results do not depend on the
  thread count nor on how often a checkpoint is written (rust/run/src/protocol/tests.rs checks
  that the records are bit-identical), and a preset's name is informational.

Everything else (grains, contact law, step, tolerance, the rest of the protocol, base seed…)
changes the records, so mixing it into one directory would mix two experiments.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any


def campaign_identity(config: Mapping[str, Any]) -> dict[str, Any]:
    """The part of a resolved config that identifies its campaign (a copy, fields dropped)."""
    from drumrheo import _core

    return dict(json.loads(_core.campaign_identity(json.dumps(dict(config)))))


def _first_difference(stored: Any, wanted: Any, path: tuple[str, ...]) -> str | None:
    if isinstance(stored, Mapping) and isinstance(wanted, Mapping):
        for key in sorted(set(stored) | set(wanted)):
            found = _first_difference(stored.get(key), wanted.get(key), (*path, str(key)))
            if found is not None:
                return found
        return None
    if stored != wanted:
        return f"{'.'.join(path)} = {stored!r} there, {wanted!r} here"
    return None


def identity_difference(stored: Mapping[str, Any], wanted: Mapping[str, Any]) -> str | None:
    """None when both configs are of one campaign, else the dotted name and both values of the
    first field (in sorted order) where their identities differ."""
    return _first_difference(campaign_identity(stored), campaign_identity(wanted), ())


def grow(stored: Mapping[str, Any], wanted: Mapping[str, Any]) -> dict[str, Any]:
    """The stored config grown by ``wanted`` (same campaign): the union of the speeds in
    first-seen order and the larger run count; every other field as stored."""
    merged = json.loads(json.dumps(dict(stored)))
    speeds = [float(r) for r in stored["drum"]["rpm"]]
    speeds += [float(r) for r in wanted["drum"]["rpm"] if float(r) not in speeds]
    merged["drum"]["rpm"] = speeds
    merged["protocol"]["runs"] = max(int(stored["protocol"]["runs"]),
                                     int(wanted["protocol"]["runs"]))
    return dict(merged)
