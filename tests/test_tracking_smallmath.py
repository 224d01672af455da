import numpy as np
import pytest

from navapp.tracking.smallmath import inverse_3x3, solve_3x3


@pytest.mark.parametrize("seed", range(6))
def test_inverse_and_solve_match_numpy_on_mixed_unit_covariances(seed):
    # the filter's (mm, rad, 1/mm) scales: diagonals 1e0 .. 1e-10
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(3, 3))
    d = np.diag([1.0, 1e-3, 1e-5])
    cov = d @ (a @ a.T + 0.1 * np.eye(3)) @ d
    inv = inverse_3x3(cov)
    np.testing.assert_allclose(inv, np.linalg.inv(cov), rtol=1e-9)
    b = rng.normal(size=3)
    np.testing.assert_allclose(solve_3x3(cov, b), np.linalg.solve(cov, b), rtol=1e-9)


def test_non_symmetric_and_list_input():
    a = [[2.0, 1.0, 0.5], [0.3, 3.0, 0.2], [0.1, 0.4, 1.5]]
    np.testing.assert_allclose(inverse_3x3(a), np.linalg.inv(np.array(a)), rtol=1e-12)


def test_degenerate_inputs_behave_as_numpy():
    with pytest.raises(np.linalg.LinAlgError):
        inverse_3x3(np.zeros((3, 3)))
    singular = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [1.0, 0.0, 1.0]])
    with pytest.raises(np.linalg.LinAlgError):
        inverse_3x3(singular)
    # a negative diagonal takes numpy's path
    a = np.array([[-2.0, 0.1, 0.0], [0.1, 1.0, 0.0], [0.0, 0.0, 3.0]])
    np.testing.assert_allclose(inverse_3x3(a), np.linalg.inv(a))
