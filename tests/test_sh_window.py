"""Windows against ringing: Hann and Lanczos factors, the automatic non-negative window."""

from __future__ import annotations

import math

import numpy as np
import pytest

from shprobe import sh
from shprobe.errors import InvalidArgumentError


def test_hann_and_lanczos_values():
    # order 2, cutoff 3 (the default order + 1)
    np.testing.assert_allclose(sh.hann_window(2), [1.0, 0.75, 0.25], atol=1e-15)
    s = math.sin
    np.testing.assert_allclose(
        sh.lanczos_window(2), [1.0, s(math.pi / 3) / (math.pi / 3), s(2 * math.pi / 3) / (2 * math.pi / 3)], atol=1e-15
    )
    # bands at or beyond the cutoff are removed
    np.testing.assert_allclose(sh.hann_window(4, cutoff=2.5), [1.0, 0.5 * (1 + math.cos(math.pi / 2.5)),
                                                              0.5 * (1 + math.cos(2 * math.pi / 2.5)), 0.0, 0.0])
    assert sh.lanczos_window(4, cutoff=2.0)[2:].tolist() == [0.0, 0.0, 0.0]
    c = np.arange(1.0, 10.0)
    np.testing.assert_allclose(sh.window(c, "hann"), c * np.repeat([1.0, 0.75, 0.25], [1, 3, 5]))
    np.testing.assert_array_equal(sh.window(c, sh.WindowKind.NONE), c)


def dense_check_directions():
    """A direction set independent of the one the auto window uses (random, fixed seed)."""
    rng = np.random.default_rng(99)
    d = rng.normal(size=(20000, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


@pytest.mark.parametrize("order", [2, 4, 8])
def test_auto_window_removes_negative_irradiance_of_a_directional_light(order):
    """The plain expansion of a delta light rings below zero; the auto window lifts it to >= 0."""
    d = np.array([0.36, 0.48, 0.8])
    c = sh.eval_basis_f64(d[None], order)[0]
    check = dense_check_directions()
    plain = sh.irradiance_f64(c, check)
    if order > 2:  # at order 2 the delta's irradiance (0.0625 facing away) is positive already
        assert plain.min() < -1e-3
    cutoff = sh.auto_window_cutoff(c)
    windowed = sh.window(c, "auto")
    e = sh.irradiance_f64(windowed, check)
    # the guarantee holds on the auto window's own Fibonacci set; elsewhere up to a hair
    on_set = sh.irradiance_f64(windowed, sh.fibonacci_sphere(sh.AUTO_WINDOW_DIRECTIONS))
    assert on_set.min() >= 0.0
    assert e.min() >= -1e-6 * e.max()
    if order > 2:
        assert math.isfinite(cutoff)
        np.testing.assert_allclose(windowed, sh.window(c, "lanczos", cutoff=cutoff))
        # the weakest such window: a little less damping goes negative again
        weaker = sh.window(c, "lanczos", cutoff=cutoff * 1.02)
        assert sh.irradiance_f64(weaker, sh.fibonacci_sphere(sh.AUTO_WINDOW_DIRECTIONS)).min() < 0.0


def test_auto_window_radiance_target():
    d = np.array([0.0, 1.0, 0.0])
    c = sh.eval_basis_f64(d[None], 2)[0]
    assert sh.eval_basis_f64(dense_check_directions(), 2).dot(c).min() < 0.0  # ringing radiance
    w = sh.window(c, sh.WindowKind.AUTO, target=sh.WindowTarget.RADIANCE)
    assert (sh.eval_basis_f64(sh.fibonacci_sphere(sh.AUTO_WINDOW_DIRECTIONS), 2) @ w).min() >= 0.0


def test_auto_window_leaves_non_negative_function_alone(rng):
    c = np.zeros((9, 3))
    c[0] = [3.0, 2.0, 1.0]
    c[1:4] = 0.1 * rng.normal(size=(3, 3))  # gentle gradient, positive everywhere
    assert sh.auto_window_cutoff(c) == math.inf
    np.testing.assert_array_equal(sh.window(c, "auto"), c)


def test_window_rejects_bad_input():
    c = np.ones(9)
    with pytest.raises(InvalidArgumentError, match="kind"):
        sh.window(c, "gauss")
    with pytest.raises(InvalidArgumentError, match="cutoff"):
        sh.window(c, "hann", cutoff=0.0)
    with pytest.raises(InvalidArgumentError, match="cutoff"):
        sh.window(c, "auto", cutoff=3.0)
    neg = np.zeros(9)
    neg[0] = -1.0
    with pytest.raises(InvalidArgumentError, match="negative mean"):
        sh.window(neg, "auto")


@pytest.mark.parametrize("kind", ["hann", "lanczos", "auto"])
def test_warp_input_gives_a_warp_array_on_its_device(device, rng, kind):
    import warp as wp

    coeffs = rng.normal(size=(16, 3))
    coeffs[0] += 4.0
    expected = sh.window(coeffs, kind)
    got = sh.window(wp.array(coeffs.astype(np.float32), dtype=wp.float32, device=device), kind)
    assert isinstance(got, wp.array) and got.device == wp.get_device(device) and got.dtype == wp.float32
    # the same float64 arithmetic on float32-rounded input
    np.testing.assert_allclose(got.numpy(), expected, rtol=1e-6, atol=1e-6 * np.abs(expected).max())
    assert isinstance(sh.window(coeffs, kind, device=device), np.ndarray)  # numpy in, numpy out
