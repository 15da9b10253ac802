"""Recall curves and extremes."""

from __future__ import annotations

import numpy as np
import pytest

from verigan._errors import InputError
from verigan.recall import extremes, radii, recall_curve


def test_recall_curve_counts_images_within_each_radius():
    d = np.array([0.5, 0.1, 0.3, 0.3])
    np.testing.assert_array_equal(recall_curve(d, [0.0, 0.1, 0.29, 0.3, 1.0]), [0, 0.25, 0.25, 0.75, 1.0])


def test_curve_is_monotone_and_bracketed(rng):
    lower = rng.uniform(0, 1, 50)
    upper = lower + rng.uniform(0, 0.1, 50)
    r = radii(lower, upper)
    assert r[0] == 0 and r[-1] > upper.max()
    lo_curve, hi_curve = recall_curve(upper, r), recall_curve(lower, r)
    assert np.all(np.diff(lo_curve) >= 0)
    assert np.all(lo_curve <= hi_curve)
    assert hi_curve[-1] == 1


def test_extremes():
    closest, furthest = extremes([3.0, 1.0, 2.0, 5.0], k=2)
    np.testing.assert_array_equal(closest, [1, 2])
    np.testing.assert_array_equal(furthest, [3, 0])
    with pytest.raises(InputError):
        recall_curve([], [0.1])
