"""`gdn_core.logistic.sigmoid`: the logistic function, finite and warning-free for any |x|."""

import warnings

import numpy as np

from gdn_core.logistic import sigmoid


def test_sigmoid_is_the_logistic_function():
    x = np.linspace(-30.0, 30.0, 601)
    np.testing.assert_allclose(sigmoid(x), 1.0 / (1.0 + np.exp(-x)), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(sigmoid(x) + sigmoid(-x), 1.0, atol=1e-15)
    assert sigmoid(0.0) == 0.5 and sigmoid(np.float32(2.0)).dtype == np.float64


def test_sigmoid_saturates_without_overflow():
    x = np.array([-1e308, -800.0, -40.0, 40.0, 800.0, 1e308])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warning
        p = sigmoid(x)
    np.testing.assert_array_equal(p, [0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    assert np.all(np.diff(sigmoid(np.linspace(-50, 50, 1001))) >= 0)
