"""Line of sight to the target (oavc.occlusion) against a brute-force sampling of the segment."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from oavc.occlusion import line_of_sight, segment_circle_distance, target_visibility

SAMPLES = 4001  # points along each segment for the brute force

coordinate = st.floats(-5.0, 5.0, allow_nan=False)
point = st.tuples(coordinate, coordinate)


def brute_force(start, end, circle):
    """Sampled least distance from the circle's centre to the segment, and the sample spacing."""
    s = np.linspace(0.0, 1.0, SAMPLES)[:, None]
    a, b = np.asarray(start, float), np.asarray(end, float)
    points = a + s * (b - a)
    spacing = np.hypot(*(b - a)) / (SAMPLES - 1)
    return float(np.min(np.hypot(*(points - np.asarray(circle[:2])).T))), spacing


@settings(max_examples=300, deadline=None)
@given(
    start=point,
    end=point,
    circles=st.lists(
        st.tuples(coordinate, coordinate, st.floats(0.05, 3.0)), min_size=1, max_size=6
    ),
)
def test_line_of_sight_matches_dense_sampling(start, end, circles):
    """A sampled point strictly inside a circle means blocked; all samples farther than R plus
    half the spacing mean clear (the distance along the segment is 1-Lipschitz)."""
    seen = line_of_sight(np.array([start]), np.array(end), np.array(circles))[0]
    verdicts = []
    for circle in circles:
        sampled, spacing = brute_force(start, end, circle)
        if sampled < circle[2]:
            verdicts.append(True)  # blocked for sure
        elif sampled > circle[2] + spacing:
            verdicts.append(False)  # clear for sure
        else:
            verdicts.append(None)  # grazing: the sampling cannot tell
    if any(v is True for v in verdicts):
        assert not seen
    elif all(v is False for v in verdicts):
        assert seen


@settings(max_examples=200, deadline=None)
@given(start=point, end=point, centre=point)
def test_distance_is_the_sampled_minimum(start, end, centre):
    exact = segment_circle_distance(np.array([start]), np.array(end), np.array([centre]))[0, 0]
    sampled, spacing = brute_force(start, end, (*centre, 1.0))
    assert exact <= sampled + 1e-12
    assert sampled - exact <= spacing / 2 + 1e-9


def test_vectorized_over_agents_and_circles():
    agents = np.array([[0.0, 0.0], [0.0, 2.0], [4.0, -3.0], [5.0, 0.5]])
    target = np.array([4.0, 0.0])
    circles = np.array([[2.0, 0.0, 0.5], [2.0, 3.0, 0.4]])
    # behind the first pillar; clear above it; clear from below; beyond the target (the pillar
    # is not between them)
    np.testing.assert_array_equal(line_of_sight(agents, target, circles), [False, True, True, True])
    tangent = line_of_sight(np.array([[0.0, 0.5]]), np.array([4.0, 0.5]), circles[:1])
    assert tangent[0]  # touching the circle is not crossing it


def test_visibility_combines_range_and_occlusion():
    agents = np.array([[0.0, 0.0], [3.0, 3.0], [10.0, 0.0], [4.0, 1.0]])
    target = np.array([4.0, 0.0])
    circles = np.array([[2.0, 0.0, 0.5]])
    assert (
        target_visibility(agents, target, circles, line_of_sight_on=False, max_range=None) is None
    )
    np.testing.assert_array_equal(
        target_visibility(agents, target, circles, line_of_sight_on=True, max_range=None),
        [False, True, True, True],
    )
    np.testing.assert_array_equal(
        target_visibility(agents, target, circles, line_of_sight_on=False, max_range=4.0),
        [True, True, False, True],
    )
    np.testing.assert_array_equal(
        target_visibility(agents, target, circles, line_of_sight_on=True, max_range=4.0),
        [False, True, False, True],
    )
    no_obstacles = target_visibility(
        agents, target, np.zeros((0, 3)), line_of_sight_on=True, max_range=None
    )
    assert no_obstacles.all()
