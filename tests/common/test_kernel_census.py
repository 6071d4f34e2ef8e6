"""common.kernel_census: the signatures a process took on after the census are named, the earlier ones not."""

from __future__ import annotations

import numpy as np
from numba import njit

from common.checks import all_finite
from common.kernel_census import KernelCensus


def test_a_signature_added_after_the_census_is_named_and_the_earlier_ones_are_not():
    all_finite(np.zeros(2))  # a signature before the census
    census = KernelCensus()
    assert census.late() == []
    all_finite(np.zeros(2))  # the same signature again: nothing new
    assert census.late() == []
    all_finite(np.zeros(4, np.float32)[::2])  # a type no code passes: a new signature (compiled or loaded)
    assert census.late() == ["common.checks.all_finite(array(float32, 1d, A))"]
    assert KernelCensus().late() == []  # a new census starts from here


def test_kernels_outside_the_projects_packages_are_not_counted():
    @njit
    def twice(x):
        return 2 * x

    census = KernelCensus()
    twice(1.0)
    assert census.late() == []
