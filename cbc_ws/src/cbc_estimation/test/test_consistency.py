"""NEES statistics (cbc_estimation.consistency)."""

import numpy as np
import pytest
from scipy.stats import t as student_t

from cbc_estimation.consistency import (average_band, axis_nees, bisect_nees, bisection_end, bisection_end_note,
                                       clustered_mean_ci, monte_carlo_cells)


def test_bisect_nees_finds_the_setting_of_a_nees_at_its_dof():
    # a NEES that falls as the setting grows, 3 at 2.0
    setting, tried = bisect_nees(lambda x: 6.0 / x, 3, -1.0, 1.0, 20)
    assert setting == pytest.approx(2.0, rel=1e-4) and len(tried) == 20
    assert tried[0] == (1.0, 6.0)                      # the first guess is the middle of [0.1, 10]


def test_monte_carlo_cells_count_each_cell_against_its_band():
    """Cells of 20 runs at 3 dof: one averaging 3 (in band), one 6 (above), one 1 (below), one
    seen by too few runs (left out); shares by group and overall."""
    runs = 20
    cells = {"in": [3.0] * runs, "above": [6.0] * runs, "below": [1.0] * runs, "rare": [3.0] * 5}
    groups = {"in": "group I", "above": "group I", "below": "group II", "rare": "group II"}
    out = monte_carlo_cells(cells, groups, 3, runs)
    low, high = average_band(3, runs)
    assert low < 3.0 < high and not low < 6.0 < high and not low < 1.0 < high
    assert out["all"]["cells"] == 3 and out["all"]["share_in_band"] == pytest.approx(1 / 3)
    assert out["all"]["share_above"] == pytest.approx(1 / 3) and out["all"]["share_below"] == pytest.approx(1 / 3)
    assert out["group I"]["cells"] == 2 and out["group I"]["share_in_band"] == 0.5
    assert out["group II"]["cells"] == 1 and out["group II"]["share_below"] == 1.0
    assert (out["all"]["band_low"], out["all"]["band_high"]) == (low, high)
    assert list(out) == ["all", "group I", "group II"]


def test_track_clustered_interval_widens_with_correlated_samples():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 1.0, 400)
    lo, hi = clustered_mean_ci(x, [(k,) for k in range(400)])          # every sample its own track
    assert (hi - lo) / 2 == pytest.approx(1.96 * x.std() / np.sqrt(400), rel=1e-9)
    tracks = [(k // 20,) for k in range(400)]
    y = np.repeat(rng.normal(3.0, 1.0, 20), 20)                       # 20 tracks of 20 equal samples
    lo_c, hi_c = clustered_mean_ci(y, tracks)
    assert (hi_c - lo_c) / 2 == pytest.approx(1.96 * y.std() / np.sqrt(20), rel=1e-9)


def test_episode_clustered_interval_is_the_t_interval_of_the_episode_means():
    """With few clusters (episodes) of equal size the interval is Student's t interval of
    the cluster means; one cluster gives no interval."""
    rng = np.random.default_rng(1)
    x = rng.normal(3.0, 1.0, 400)
    episodes = [(k // 100,) for k in range(400)]
    means = x.reshape(4, 100).mean(axis=1)
    half = student_t.ppf(0.975, 3) * means.std(ddof=1) / 2
    lo, hi = clustered_mean_ci(x, episodes, few_clusters=True)
    assert lo == pytest.approx(x.mean() - half, rel=1e-9) and hi == pytest.approx(x.mean() + half, rel=1e-9)
    assert np.isnan(clustered_mean_ci(x, [(0,)] * 400, few_clusters=True)).all()


def test_axis_nees_splits_the_error_along_the_line_of_sight():
    """Hand-computed: a neighbour straight ahead (radial = x) and one to the left (radial = y)."""
    P = np.diag([4.0, 1.0, 9.0, 1.0, 1.0, 1.0]) * 1e-2
    err = np.array([0.1, 0.1, 0.3, 0.1, 0.2, 0.0])
    ahead = axis_nees(err, P, np.array([2.0, 0.0, 0.1]))
    assert ahead == pytest.approx({"plkf_nees_radial": 0.25, "plkf_nees_tangential": 1.0,
                                   "plkf_nees_vertical": 1.0, "plkf_nees_planar_velocity": 5.0})
    left = axis_nees(err, P, np.array([0.0, 2.0, 0.1]))
    assert left["plkf_nees_radial"] == pytest.approx(1.0) and left["plkf_nees_tangential"] == pytest.approx(0.25)
    from cbc_estimation.bench import AXIS_NEES_PARTS
    assert set(ahead) == {key for key, _, _ in AXIS_NEES_PARTS}      # the bench's per-axis table


@pytest.mark.parametrize("nees, end", [(lambda x: 6.0 / x, None), (lambda x: 100.0 / x, "upper"),
                                       (lambda x: 0.1 / x, "lower")])
def test_a_bisection_that_never_brackets_its_dof_says_which_end_it_stopped_at(nees, end):
    # in [0.1, 10]: 6 / x crosses 3 at 2; 100 / x stays above 3 (at 10: 10); 0.1 / x stays below
    setting, tried = bisect_nees(nees, 3, -1.0, 1.0, 7)
    assert bisection_end(tried, 3) == end
    note = bisection_end_note(tried, 3, "rate")
    assert note == {None: None, "upper": "the search's upper end: the NEES is above 3 at every rate tried "
                                         "(overconfident still)",
                    "lower": "the search's lower end: the NEES is below 3 at every rate tried (cautious still)"}[end]
    if end == "upper":
        assert setting > 9.0
    if end == "lower":
        assert setting < 0.11
