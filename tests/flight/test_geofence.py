"""The geofence (rossgc_mav/flight/geofence.py) as PX4 judges it: inside one inclusion area is enough,
inside any exclusion area breaches, GF_MAX_HOR_DIST / GF_MAX_VER_DIST from home (0: no limit), and the
reasons name what is breached with the numbers; the GF_ACTION response per mode."""
from __future__ import annotations

import numpy as np
import pytest

from rossgc_mav.flight.geofence import CircleFence, Geofence, PolygonFence, breach_response

HOME = np.zeros(3)
SQUARE = PolygonFence([[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]])  # 20 m square about home


def test_polygon_contains_by_ray_casting_and_measures_the_distance_to_its_boundary():
    # an L shape (concave): the notch is outside
    ell = PolygonFence([[0, 0], [4, 0], [4, 1], [1, 1], [1, 4], [0, 4]])
    assert ell.contains([0.5, 3.0]) and ell.contains([3.0, 0.5]) and not ell.contains([2.0, 2.0])
    assert ell.contains([4.0, 0.5]) and ell.contains([0.0, 0.0])  # on an edge, at a vertex: inside
    assert ell.distance_m([2.0, 2.0]) == pytest.approx(1.0) and ell.distance_m([-3.0, 0.0]) == pytest.approx(3.0)
    clockwise = PolygonFence(SQUARE.vertices_m[::-1])
    for p in ([0, 0], [9.9, -9.9], [10.1, 0], [0, -30]):
        assert clockwise.contains(p) == SQUARE.contains(p)


def test_shapes_are_checked_and_frozen():
    with pytest.raises(ValueError, match=r"n >= 3, found \(2, 2\)"):
        PolygonFence([[0, 0], [1, 1]])
    with pytest.raises(ValueError, match=r"expected \(n, 2\), found \(3, 3\)"):
        PolygonFence(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="not finite"):
        PolygonFence([[0, 0], [1, np.nan], [1, 1]])
    with pytest.raises(ValueError, match="radius_m: expected > 0"):
        CircleFence([0, 0], 0.0)
    with pytest.raises(ValueError, match=r"expected \(2,\)"):
        CircleFence([0, 0, 0], 5.0)
    with pytest.raises(ValueError):
        SQUARE.vertices_m[0, 0] = 99.0  # read-only


def test_inside_one_inclusion_area_is_enough_and_outside_all_names_the_nearest():
    far_circle = CircleFence([40.0, 0.0], 5.0)
    fence = Geofence((SQUARE,), (far_circle,))
    assert fence.breach([0, 0, 5], HOME) == "" and fence.breach([42, 1, 5], HOME) == ""  # in the square; the circle
    assert fence.breach([13, 0, 5], HOME) == "3.00 m outside inclusion polygon 0"
    assert fence.breach([33, 0, 5], HOME) == "2.00 m outside inclusion circle 0"  # nearer the circle
    assert not fence.contains([25, 0, 5], HOME) and fence.contains([38, 0, 5], HOME)


def test_any_exclusion_area_breaches_even_inside_an_inclusion_and_alone_only_it():
    hole = CircleFence([0.0, 0.0], 3.0, inclusion=False)
    fence = Geofence((SQUARE,), (hole,))
    assert fence.breach([1, 0, 2], HOME) == "2.00 m inside exclusion circle 0"
    assert fence.breach([5, 0, 2], HOME) == ""
    only_holes = Geofence((PolygonFence([[20, 20], [30, 20], [30, 30]], inclusion=False),), (hole,))
    assert only_holes.breach([100, -100, 2], HOME) == ""  # no inclusion areas: anywhere else is inside
    assert only_holes.breach([28, 22, 2], HOME) == "2.00 m inside exclusion polygon 0"


def test_distance_limits_from_home_zero_meaning_none_and_checked_before_the_areas():
    home = np.array([100.0, 50.0, 10.0])
    fence = Geofence().with_limits(30.0, 12.0)
    assert fence.breach(home + [30, 0, 12], home) == ""
    assert fence.breach(home + [30, 5, 0], home) == "30.4 m from home > GF_MAX_HOR_DIST 30"
    assert fence.breach(home + [0, 0, 12.5], home) == "12.5 m above home > GF_MAX_VER_DIST 12"
    assert fence.breach(home + [0, 0, -50], home) == ""  # below home: no vertical breach (PX4's is a height)
    assert Geofence().breach([1e6, 0, 1e4], HOME) == "" and not Geofence().has_areas
    both = Geofence((SQUARE,)).with_limits(5.0, 0.0)
    assert both.breach([12, 0, 1], HOME).endswith("GF_MAX_HOR_DIST 5") and both.has_areas


@pytest.mark.parametrize("gf_action, mode, expected", [
    (0, "HOLD", "none"), (1, "MISSION", "warning"), (2, "OFFBOARD", "hold"), (3, "MISSION", "return"),
    (4, "RTL", "terminate"), (5, "RTL", "land"), (2, "RTL", "warning"), (3, "RTL", "warning"),
    (2, "LAND", "warning"), (5, "LAND", "warning"), (4, "LAND", "terminate"), (9, "HOLD", "none"),
])
def test_the_response_never_replaces_a_more_severe_action(gf_action, mode, expected):
    assert breach_response(gf_action, mode) == expected
