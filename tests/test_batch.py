"""Padded, masked batches of demonstrations."""

import numpy as np
import pytest

import gcf_jax as gcf


def test_bad_trajectories_are_named():
    good = np.zeros((5, 5))
    bad = good.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match=r"trajectory 1: non-finite value at time index 3"):
        gcf.make_batch([good, bad], [np.arange(5.0), np.arange(5.0)])
    with pytest.raises(ValueError, match=r"trajectory 1: states must have shape \(T, 5\)"):
        gcf.make_batch([good, np.zeros((5, 7))], [np.arange(5.0), np.arange(5.0)])
    with pytest.raises(ValueError, match="trajectory 0: states must have width"):
        gcf.make_batch([np.zeros((5, 4))], [np.arange(5.0)])


