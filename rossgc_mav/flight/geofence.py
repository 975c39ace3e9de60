"""The geofence, as PX4's navigator Geofence judges it: pure, no MAVLink.

Areas are horizontal (PX4's fence items carry no altitude band), paper frame (world NWU [m]):
:class:`PolygonFence` (vertices (n, 2), n >= 3) and :class:`CircleFence` (centre (2,), radius), each an
inclusion or an exclusion. A position breaches the :class:`Geofence` when (PX4's
``checkPointAgainstAllGeofences``, in this order, the first one found named):

    GF_MAX_HOR_DIST  its horizontal distance from home is more than ``max_hor_dist_m`` (0: no limit)
    GF_MAX_VER_DIST  its height above home is more than ``max_ver_dist_m`` (0: no limit)
    exclusion        it is inside any exclusion area
    inclusion        there are inclusion areas and it is inside none of them

PX4 ignores MAVLink's inclusion groups (param2 of the fence items): one inclusion area is enough, so
does this. The same test refuses targets (gotos, mission items: PX4's mission feasibility check) and
watches the flight (the commander's breach action, GF_ACTION: :data:`FENCE_ACTIONS`).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["PolygonFence", "CircleFence", "Geofence", "FENCE_ACTIONS", "breach_response"]

# PX4 GF_ACTION -> what the commander does on a breach's onset (4: PX4's flight termination, motors off)
FENCE_ACTIONS = {0: "none", 1: "warning", 2: "hold", 3: "return", 4: "terminate", 5: "land"}


def _frozen_array(a, ndim: int, what: str) -> np.ndarray:
    """``a`` as a read-only float array of ``ndim`` dimensions, the last of length 2, all finite."""
    arr = np.array(a, dtype=float)
    if arr.ndim != ndim or arr.shape[-1] != 2:
        raise ValueError(f"{what}: expected {'(n, 2)' if ndim == 2 else '(2,)'}, found {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: not finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class PolygonFence:
    """A polygon area. ``vertices_m`` (n, 2) NWU [m], n >= 3, in order (either direction; even-odd rule
    for a self-intersecting one); ``inclusion``: the vehicle must be inside (else: must stay out)."""
    vertices_m: np.ndarray
    inclusion: bool = True

    def __post_init__(self):
        v = _frozen_array(self.vertices_m, 2, "polygon vertices_m")
        if len(v) < 3:
            raise ValueError(f"polygon vertices_m: expected (n, 2) with n >= 3, found {v.shape}")
        object.__setattr__(self, "vertices_m", v)

    def contains(self, xy_m) -> bool:
        """The point (2,) NWU [m] is inside (ray casting; on an edge counts as inside)."""
        p = np.asarray(xy_m, float)
        if self.distance_m(p) <= 1e-9:
            return True
        v, w = self.vertices_m, np.roll(self.vertices_m, -1, axis=0)
        crosses = (v[:, 1] > p[1]) != (w[:, 1] > p[1])
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = v[:, 0] + (p[1] - v[:, 1]) * (w[:, 0] - v[:, 0]) / (w[:, 1] - v[:, 1])
        return bool(np.count_nonzero(crosses & (p[0] < x_at)) % 2)

    def distance_m(self, xy_m) -> float:
        """Distance [m] from the point (2,) to the polygon's boundary."""
        p = np.asarray(xy_m, float)
        a, b = self.vertices_m, np.roll(self.vertices_m, -1, axis=0)
        ab = b - a
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
        return float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))


@dataclass(frozen=True, eq=False)
class CircleFence:
    """A circular area: ``centre_m`` (2,) NWU [m], ``radius_m`` [m] > 0; ``inclusion`` as for polygons."""
    centre_m: np.ndarray
    radius_m: float
    inclusion: bool = True

    def __post_init__(self):
        c = _frozen_array(self.centre_m, 1, "circle centre_m")
        if not (math.isfinite(self.radius_m) and self.radius_m > 0.0):
            raise ValueError(f"circle radius_m: expected > 0, found {self.radius_m}")
        object.__setattr__(self, "centre_m", c)
        object.__setattr__(self, "radius_m", float(self.radius_m))

    def contains(self, xy_m) -> bool:
        return self.signed_distance_m(xy_m) <= 0.0

    def signed_distance_m(self, xy_m) -> float:
        """Distance [m] from the point (2,) to the circle: > 0 outside, < 0 inside."""
        return float(np.linalg.norm(np.asarray(xy_m, float) - self.centre_m)) - self.radius_m


@dataclass(frozen=True, eq=False)
class Geofence:
    """The uploaded areas and PX4's distance limits from home (0: no limit). Empty: nothing breaches."""
    polygons: tuple[PolygonFence, ...] = ()
    circles: tuple[CircleFence, ...] = ()
    max_hor_dist_m: float = 0.0  # PX4 GF_MAX_HOR_DIST [m]
    max_ver_dist_m: float = 0.0  # PX4 GF_MAX_VER_DIST [m], height above home

    @property
    def has_areas(self) -> bool:
        return bool(self.polygons or self.circles)

    def with_limits(self, max_hor_dist_m: float, max_ver_dist_m: float) -> "Geofence":
        """These areas with the distance limits [m] (the commander's GF_MAX_HOR_DIST / GF_MAX_VER_DIST)."""
        return dataclasses.replace(self, max_hor_dist_m=float(max_hor_dist_m), max_ver_dist_m=float(max_ver_dist_m))

    def breach(self, pos_m, home_m) -> str:
        """What position ``pos_m`` (3,) NWU [m] breaches, with ``home_m`` (3,) the home: "" when inside, else
        the first breach (module docstring) with its numbers, e.g. "12.3 m outside inclusion polygon 0"."""
        p, home = np.asarray(pos_m, float), np.asarray(home_m, float)
        d_hor = float(np.hypot(*(p[0:2] - home[0:2])))
        if self.max_hor_dist_m > 0.0 and d_hor > self.max_hor_dist_m:
            return f"{d_hor:.1f} m from home > GF_MAX_HOR_DIST {self.max_hor_dist_m:g}"
        height = float(p[2] - home[2])
        if self.max_ver_dist_m > 0.0 and height > self.max_ver_dist_m:
            return f"{height:.1f} m above home > GF_MAX_VER_DIST {self.max_ver_dist_m:g}"
        xy = p[0:2]
        areas = [("polygon", k, a) for k, a in enumerate(self.polygons)] + \
                [("circle", k, a) for k, a in enumerate(self.circles)]
        for kind, k, a in areas:
            if not a.inclusion and a.contains(xy):
                return f"{_depth_m(a, xy):.2f} m inside exclusion {kind} {k}"
        inclusions = [(kind, k, a) for kind, k, a in areas if a.inclusion]
        if inclusions and not any(a.contains(xy) for _, _, a in inclusions):
            d, kind, k = min((_depth_m(a, xy), kind, k) for kind, k, a in inclusions)
            return f"{d:.2f} m outside inclusion {kind} {k}"
        return ""

    def contains(self, pos_m, home_m) -> bool:
        """``pos_m`` (3,) NWU [m] breaches nothing (a target that may be flown to)."""
        return not self.breach(pos_m, home_m)


def breach_response(gf_action: int, mode: str) -> str:
    """What the commander does at a breach's onset with GF_ACTION ``gf_action`` in commander mode ``mode``:
    a FENCE_ACTIONS value, "warning" where a hold or return would replace a landing or a return and a
    landing would replace a landing (PX4's failsafe keeps the more severe action: hold < return < land
    < terminate); an unknown GF_ACTION: "none"."""
    action = FENCE_ACTIONS.get(gf_action, "none")
    if (action in ("hold", "return") and mode in ("LAND", "RTL")) or (action == "land" and mode == "LAND"):
        return "warning"
    return action


def _depth_m(area, xy) -> float:
    """Distance [m] from the point (2,) to the area's boundary."""
    return abs(area.signed_distance_m(xy)) if isinstance(area, CircleFence) else area.distance_m(xy)
