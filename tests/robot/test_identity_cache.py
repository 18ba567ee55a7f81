"""The identity cache behind the grasp surfaces and the sampled grasps."""

import numpy as np
import pytest

from robot.identity_cache import IdentityCache


def test_values_are_computed_once_per_owner_and_extra_and_the_oldest_goes_first():
    calls: list[tuple] = []
    cache = IdentityCache(2)

    def value(owner, extra):
        return cache.get(owner, extra, lambda: calls.append((id(owner), extra)) or len(calls))

    a, b, c = np.zeros(3), np.zeros(3), np.zeros(3)  # equal by value, not the same object
    assert value(a, (1,)) == value(a, (1,)) == 1
    assert value(b, (1,)) == 2  # another owner, though equal to the first
    assert value(a, (2,)) == 3 and len(cache) == 2  # (a, 1) went out
    assert value(a, (1,)) == 4
    assert value(c, (1,)) == 5 and len(calls) == 5


def test_a_cache_of_no_entries_is_refused():
    with pytest.raises(ValueError, match="size must be >= 1"):
        IdentityCache(0)
