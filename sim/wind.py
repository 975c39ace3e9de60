"""Wind for the SITL plant: a steady mean wind plus gusts, each axis a first-order Gauss-Markov
process (the one-pole form of a Dryden gust filter) with correlation time ``gust_time_s`` and
standard deviation ``gust_m_s`` horizontally, half that vertically (the Dryden low-altitude
model's sigma_w / sigma_u near the ground, MIL-F-8785C), updated exactly (not Euler) over each
interval it is advanced.

Frame: world NWU (paper frame), velocity of the air [m/s]. The plant feels it through its linear
drag, which acts on the air-relative velocity: drag = -D (v - wind) (sim/plant.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .random_blocks import NormalBlocks

__all__ = ["Wind", "WindSpec"]

_VERTICAL_GUST = 0.5  # vertical / horizontal gust standard deviation


@dataclass(frozen=True)
class WindSpec:
    """What the wind is like.

    mean_m_s : horizontal mean speed [m/s]
    from_deg : direction it blows FROM, degrees clockwise from north (meteorological; 270 = a
        west wind blowing east); None: drawn uniformly from the wind's seeded generator
    gust_m_s : standard deviation of the gust on each horizontal world axis [m/s] (vertical: half)
    gust_time_s : correlation time of the gusts [s]
    """

    mean_m_s: float = 0.0
    from_deg: float | None = None
    gust_m_s: float = 0.0
    gust_time_s: float = 2.0

    def __post_init__(self):
        for name in ("mean_m_s", "gust_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"wind: {name} must be a finite number >= 0, found {v!r}")
        if not (math.isfinite(self.gust_time_s) and self.gust_time_s > 0.0):
            raise ValueError(f"wind: gust_time_s must be > 0, found {self.gust_time_s!r}")
        if self.from_deg is not None and not math.isfinite(self.from_deg):
            raise ValueError(f"wind: from_deg must be finite or None, found {self.from_deg!r}")


class Wind:
    """One realisation of a WindSpec: ``advance(dt_s)`` gives the wind to hold over the next dt_s."""

    def __init__(self, spec: WindSpec, rng: np.random.Generator):
        self.spec = spec
        chi = math.radians(spec.from_deg if spec.from_deg is not None else rng.uniform(0.0, 360.0))
        # blowing from chi towards chi + 180 deg: NED (-cos, -sin, 0) -> NWU (-cos, +sin, 0)
        self.mean_nwu_m_s = spec.mean_m_s * np.array([-math.cos(chi), math.sin(chi), 0.0])
        self._sigma = spec.gust_m_s * np.array([1.0, 1.0, _VERTICAL_GUST])
        self._normals = NormalBlocks(rng, 3, self._sigma)
        self._gust = self._normals.next().copy()  # stationary start
        self._dt_s = math.nan
        self._keep = self._spread = 0.0  # e^(-dt/tau), sqrt(1 - e^(-2 dt/tau)) for the last dt

    @property
    def now_m_s(self) -> np.ndarray:
        """(3,) the wind [m/s, world NWU] currently held."""
        return self.mean_nwu_m_s + self._gust

    def advance(self, dt_s: float) -> np.ndarray:
        """(3,) the wind [m/s, world NWU] to hold over the next dt_s [s]; the gust then moves on
        by dt_s (exact discretisation: g <- g e^(-dt/tau) + sigma sqrt(1 - e^(-2 dt/tau)) n, per axis)."""
        now = self.now_m_s
        if dt_s > 0.0 and self.spec.gust_m_s > 0.0:
            if dt_s != self._dt_s:  # a fixed step in practice: the factors are computed once
                self._dt_s, self._keep = dt_s, math.exp(-dt_s / self.spec.gust_time_s)
                self._spread = math.sqrt(1.0 - self._keep * self._keep)
            self._gust = self._keep * self._gust + self._spread * self._normals.next()
        return now
