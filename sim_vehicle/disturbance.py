"""External disturbance acceleration of Sec. 4: d = A sin(w t) + N(0, sigma) per axis.

The noise is drawn for every control sample from a seeded generator and held over the sample;
the sinusoid is evaluated at the continuous sub-step time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sim_vehicle.scenario import Disturbance


@dataclass(frozen=True)
class DisturbanceSample:
    """The disturbance over one control sample: a sinusoid plus a held noise vector."""

    model: Disturbance
    noise_m_s2: NDArray[np.float64]

    def at(self, t_s: float) -> NDArray[np.float64]:
        return np.array(self.at_scalar(t_s))

    def at_scalar(self, t_s: float) -> tuple[float, float]:
        """(dx, dz) at ``t_s`` as plain floats, for the scalar integrator."""
        m = self.model
        wave = m.amplitude_m_s2 * math.sin(m.frequency_rad_s * t_s)
        return wave + float(self.noise_m_s2[0]), wave + float(self.noise_m_s2[1])


def noise_table(model: Disturbance, rng: np.random.Generator, samples: int) -> NDArray[np.float64]:
    """The held noise of ``samples`` control samples, one row each, drawn in one call: the
    same numbers as drawing two normals per sample in turn (numpy's generators fill arrays in
    order), at a fraction of the cost. Always drawn, so a zero sigma keeps streams aligned."""
    return model.sigma_m_s2 * rng.standard_normal((samples, 2))
