"""The analysis frame of docs/physics.md §4, in which fields.parquet is written (docs/dataset.md).

x along the mean free surface pointing downhill, z out of the bed. It is part of the data
contract (the fields' columns are projections on it), so the synthetic writers and the fields
both take it from here.
"""

from __future__ import annotations

import math

import numpy as np


def analysis_basis(surface_angle_deg: float, omega: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (e_x, e_z) of the analysis frame, in lab components.

    ``surface_angle_deg`` is the signed lab angle α of the mean free surface (the line's direction
    measured counter-clockwise from +x, in (−90°, 90°]); it is positive for a counter-clockwise
    drum, whose bed is carried up on the +x side. e_z = (−sin α, cos α) points out of the bed;
    e_x is the line's direction that goes downhill (negative y component). For a level surface the
    sense of rotation decides: the flow goes toward −x when Ω ≥ 0. For Ω > 0 the pair (e_x, e_z)
    is left-handed; components are projections, so this does not matter (docs/dataset.md).
    """
    a = math.radians(surface_angle_deg)
    t = np.array([math.cos(a), math.sin(a)])
    e_z = np.array([-math.sin(a), math.cos(a)])
    downhill_is_minus_t = t[1] > 0 or (t[1] == 0 and omega >= 0)
    e_x = -t if downhill_is_minus_t else t
    return e_x, e_z


def wrap_line_angle(deg: float) -> float:
    """A line's direction angle wrapped into (−90°, 90°]."""
    return 90.0 - ((90.0 - deg) % 180.0)
