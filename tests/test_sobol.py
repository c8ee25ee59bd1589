"""ehopt.verify.sobol gives SciPy's scrambled Sobol points bit for bit, without scipy.stats.

The sample level, the elimination's counterexample search and the region search draw their
points from it; were they to move, refutations (and the points they name) would move too.
"""

import warnings

import numpy as np
import pytest

from ehopt.verify.sobol import sobol


@pytest.mark.parametrize("d,n,seed", [
    (1, 16, 0), (3, 2**16, 0),  # claim (a)'s sample level: 3 variables, 2**16 points
    (33, 2**14, 0),  # claim (b): 33 variables
    (5, 256, 7), (4, 256, 7),  # the elimination's search (seed 7)
    (2, 2**12, 0), (40, 1024, 123), (2, 1, 3), (6, 100, 5), (3, 2, 1),
])
def test_the_points_are_scipys(d, n, seed):
    from scipy.stats import qmc

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SciPy's note on n not a power of 2
        expected = qmc.Sobol(d, scramble=True, seed=seed).random(n)
    got = sobol(d, n, seed)
    assert got.dtype == np.float64 and got.shape == (n, d)
    assert np.array_equal(got, expected)


def test_the_points_lie_in_the_unit_cube_and_depend_on_the_seed():
    a, b = sobol(4, 1024, 0), sobol(4, 1024, 1)
    assert (a >= 0).all() and (a < 1).all() and not np.array_equal(a, b)
    # balance of a base-2 net: each half of each axis holds exactly half of the points
    assert ((a < 0.5).sum(axis=0) == 512).all()


@pytest.mark.parametrize("d,n", [(0, 4), (2, 0), (2, 2**31)])
def test_bad_sizes_are_refused(d, n):
    with pytest.raises(ValueError, match="sobol"):
        sobol(d, n, 0)
