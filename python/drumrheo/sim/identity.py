"""Campaign identity: which resolved configs may share one dataset directory.

The one definition on the Python side (`drumrheo.sim.runner.prepare_output` applies it to
``DIR/config.toml``). Two resolved configs belong to the same campaign when they are equal once
`campaign_identity` has dropped

* ``drum.rpm`` and ``protocol.runs`` (`GROWABLE`): a campaign may grow (more speeds, more runs);
  the stored config becomes the union (`grow`: speeds in first-seen order, the larger run count),
  so existing runs stay valid and are skipped;
* ``solver.threads``, ``protocol.checkpoint_s`` and ``preset`` (`IGNORED`): results do not depend
  on the thread count nor on how often a checkpoint is written (rust/run/src/protocol.rs tests that
  the records are bit-identical), and a preset's name is informational.

Everything else (grains, contact law, step, tolerance, the rest of the protocol, base seed…)
changes the records, so mixing it into one directory would mix two experiments.

The engine has its own run identity, for a checkpoint (`identity` in rust/run/src/protocol.rs): the
same config with ``solver.threads``, ``drum.rpm``, ``protocol.runs``, ``protocol.checkpoint_s`` and
``preset`` blanked, plus the run's rpm, run index, run seed and ``contacts`` setting.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Mapping
from typing import Any

#: Fields that may differ between calls on one directory: the stored config grows to the union.
GROWABLE: tuple[tuple[str, ...], ...] = (("drum", "rpm"), ("protocol", "runs"))
#: Fields that do not change the records.
IGNORED: tuple[tuple[str, ...], ...] = (
    ("solver", "threads"),
    ("protocol", "checkpoint_s"),
    ("preset",),
)


def campaign_identity(config: Mapping[str, Any]) -> dict[str, Any]:
    """The part of a resolved config that identifies its campaign (a copy, fields dropped)."""
    out = copy.deepcopy(dict(config))
    for path in (*GROWABLE, *IGNORED):
        node: Any = out
        for key in path[:-1]:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.pop(path[-1], None)
    return out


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
