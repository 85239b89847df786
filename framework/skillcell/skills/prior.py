"""The covariance prior of every skill model: one pseudo-observation per component, per kind of
coordinate. A few demonstrations leave directions unseen, and a component over only a few of
them is otherwise tight in every frame, the irrelevant ones too; the prior keeps both from
counting as certainties.
"""

from __future__ import annotations

import numpy as np

from skillcell.models.frames import Layout

POSITION = 1e-4      # m^2: 1 cm
QUATERNION = 1e-3    # about 3.6 degrees
OTHER = 2.5e-5       # m^2 for the finger gap: 5 mm


def covariance_prior(layout: Layout) -> np.ndarray:
    """``(D,)`` prior variance of each coordinate of a state of this layout."""
    reg = np.full(layout.dim, OTHER)
    for pos, quat in zip(layout.position_slices, layout.quaternion_slices, strict=True):
        reg[pos], reg[quat] = POSITION, QUATERNION
    return reg
