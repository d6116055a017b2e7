"""The demonstrations' coverage: distances in kernel widths, the held-out threshold, the rule, the blob form."""

import numpy as np
import pytest

from shared.coverage import SINGLE_DEMONSTRATION_THRESHOLD, DemonstrationCoverage


def line(y: float, n: int = 30, theta: float = 0.0) -> np.ndarray:
    return np.column_stack([np.linspace(0.0, 3.0, n), np.full(n, y), np.full(n, theta)])


def demos(*ys):
    return [(line(y), np.ones(30, int)) for y in ys]


def test_distance_is_in_kernel_widths_with_periodic_headings():
    coverage = DemonstrationCoverage((0.1, 0.1, 0.2), {2: (-np.pi, np.pi)}, start_steps=0).fit(
        [(line(0.0, theta=np.pi - 0.05), np.ones(30, int)), (line(0.02, theta=-np.pi + 0.05), np.ones(30, int))])
    # 0.3 m from the first line (3 widths); 0.28 m and 0.1 rad (across ±π) from the second
    assert coverage.distance([0.0, 0.3, np.pi - 0.05])[0] == pytest.approx(np.hypot(2.8, 0.5), abs=1e-9)
    assert coverage.distance([0.0, 0.0, -np.pi + 0.05])[0] == pytest.approx(0.2, abs=1e-9)  # across ±π: 0.02 m
    assert coverage.distance(np.zeros((5, 3))).shape == (5,)


def test_the_threshold_is_the_end_of_the_held_out_range_past_the_start():
    # three demonstrations 0.1 m apart, the third starting 0.5 m off: its start does not count
    third = line(0.2)
    third[:3, 1] += 0.5
    coverage = DemonstrationCoverage((0.1, 0.1, 0.1), start_steps=3).fit(
        [(line(0.0), np.ones(30, int)), (line(0.1), np.ones(30, int)), (third, np.ones(30, int))])
    # the outer demonstrations are 0.1 m (1 width) from the middle one: the largest of 3 held-out values, × 4/3
    assert coverage.threshold_ == pytest.approx(4 / 3)
    with_start = DemonstrationCoverage((0.1, 0.1, 0.1), start_steps=0).fit(
        [(line(0.0), np.ones(30, int)), (line(0.1), np.ones(30, int)), (third, np.ones(30, int))])
    assert with_start.threshold_ > 5.0


def test_the_threshold_margin_shrinks_with_more_demonstrations():
    few = DemonstrationCoverage((0.1, 0.1, 0.1), start_steps=0).fit(demos(0.0, 0.1))
    many = DemonstrationCoverage((0.1, 0.1, 0.1), start_steps=0).fit(demos(*np.arange(10) * 0.1))
    assert few.threshold_ == pytest.approx(1.5) and many.threshold_ == pytest.approx(1.1)


def test_unmeasured_poses_are_skipped():
    Z = line(0.1)
    Z[5:10] = np.nan
    coverage = DemonstrationCoverage((0.1, 0.1, 0.1)).fit([(line(0.0), np.ones(30, int)), (Z, np.ones(30, int))])
    assert len(coverage.poses_) == 55 and np.all(np.isfinite(coverage.poses_))


def test_the_rule_needs_beyond_the_threshold_and_moving_away():
    coverage = DemonstrationCoverage((0.1, 0.1, 0.1), start_steps=8).fit(demos(0.0, 0.1, 0.2))
    threshold = coverage.threshold_
    assert coverage.uncovered(threshold + 1, previous=threshold + 0.5)
    assert not coverage.uncovered(threshold - 0.1, previous=threshold - 0.5)   # covered
    assert not coverage.uncovered(threshold + 1, previous=threshold + 2)       # coming back
    assert not coverage.uncovered(threshold + 1, previous=None)                # the first step
    assert not coverage.uncovered(1.2 * threshold, previous=threshold, scale=1.5)  # relaxed: not yet
    assert coverage.uncovered(1.5 * threshold + 1, previous=1.5 * threshold + 0.5, scale=1.5)


def test_round_trip_and_refusals():
    coverage = DemonstrationCoverage((0.1, 0.1, 0.2), {2: (-np.pi, np.pi)}).fit(demos(0.0, 0.1))
    again = DemonstrationCoverage.from_dict(coverage.to_dict())
    X = np.random.default_rng(0).uniform(-1, 3, (20, 3))
    np.testing.assert_array_equal(again.distance(X), coverage.distance(X))
    assert again.threshold_ == coverage.threshold_ and again.start_steps == coverage.start_steps
    good = coverage.to_dict()
    for bad, match in [({**good, "poses": b"123"}, "bytes of an"), ({**good, "threshold": float("nan")}, "threshold"),
                       ({**good, "bandwidth": [0.1, -1.0, 0.2]}, "bandwidth"), ({**good, "extra": 1}, "map of"),
                       ({**good, "periodic": [[7, 0.0, 1.0]]}, "periodic dimension 7"),
                       ({**good, "poses": np.full(3, np.nan).tobytes()}, "NaN")]:
        with pytest.raises(ValueError, match=match):
            DemonstrationCoverage.from_dict(bad)
    single = DemonstrationCoverage((0.1, 0.1, 0.1)).fit(demos(0.0))
    assert single.threshold_ == SINGLE_DEMONSTRATION_THRESHOLD  # nothing to hold out
    with pytest.raises(ValueError, match="at least one"):
        DemonstrationCoverage((0.1, 0.1, 0.1)).fit([])


def test_identical_demonstrations_count_once_and_a_zero_threshold_is_refused():
    """A seed recorded twice gives the same demonstration twice: held out against its twin it lies at distance 0
    from the others, and the threshold was 0 (the policy then called for help after a few steps)."""
    distinct = DemonstrationCoverage((0.1, 0.1, 0.1), start_steps=8).fit(demos(0.0, 0.1, 0.2))
    twinned = DemonstrationCoverage((0.1, 0.1, 0.1), start_steps=8).fit(demos(0.0, 0.1, 0.2, 0.2, 0.0))
    assert twinned.threshold_ == distinct.threshold_ > 0
    assert len(twinned.poses_) == 5 * 30  # every pose still counts for the distances
    alone = DemonstrationCoverage((0.1, 0.1, 0.1)).fit(demos(0.1, 0.1))
    assert alone.threshold_ == SINGLE_DEMONSTRATION_THRESHOLD  # two copies of one: one demonstration
    # different only before start_steps: every held-out pose lies on the other's, so the threshold would be 0
    first, second = line(0.0), line(0.0)
    second[:3, 1] += 0.5
    with pytest.raises(ValueError, match="coverage threshold is 0"):
        DemonstrationCoverage((0.1, 0.1, 0.1), start_steps=8).fit([(first, np.ones(30)), (second, np.ones(30))])


def test_only_the_held_out_demonstrations_set_the_threshold():
    """A takeover segment far off (0.5 m) is covered but not held out: the threshold stays the demonstrations'."""
    segment = (line(0.6, n=20), np.ones(20, int))
    alone = DemonstrationCoverage((0.1, 0.1, 0.1), start_steps=0).fit(demos(0.0, 0.1, 0.2))
    both = DemonstrationCoverage((0.1, 0.1, 0.1), start_steps=0).fit(demos(0.0, 0.1, 0.2) + [segment], held_out=3)
    assert both.threshold_ == pytest.approx(alone.threshold_) == pytest.approx(4 / 3)
    assert both.distance([3.0, 0.6, 0.0])[0] == pytest.approx(0.0, abs=1e-9)  # its poses are covered
    widened = DemonstrationCoverage((0.1, 0.1, 0.1), start_steps=0).fit(demos(0.0, 0.1, 0.2) + [segment])
    assert widened.threshold_ >= 4 * 5 / 4  # held out, the segment is 4 widths (and more) from the others
    for bad in (0, 5, True, 1.5):
        with pytest.raises(ValueError, match="held_out"):
            DemonstrationCoverage((0.1, 0.1, 0.1)).fit(demos(0.0, 0.1, 0.2) + [segment], held_out=bad)


def test_the_longest_held_out_demonstration_is_the_duration_limit():
    short, long = (line(0.0, n=20), np.ones(20, int)), (line(0.1, n=35), np.ones(35, int))
    segment = (line(0.6, n=50), np.ones(50, int))  # a takeover segment: covered, never a duration
    coverage = DemonstrationCoverage((0.1, 0.1, 0.1), start_steps=0).fit([short, long, segment], held_out=2)
    assert coverage.longest_ == 35
    assert DemonstrationCoverage((0.1, 0.1, 0.1)).fit([short]).longest_ == 20
    again = DemonstrationCoverage.from_dict(coverage.to_dict())
    assert again.longest_ == 35
    before = {k: v for k, v in coverage.to_dict().items() if k != "longest"}  # a bundle of before #28
    assert DemonstrationCoverage.from_dict(before).longest_ is None
    for bad in (0, True, 2.5, "35"):
        with pytest.raises(ValueError, match="longest"):
            DemonstrationCoverage.from_dict({**coverage.to_dict(), "longest": bad})
