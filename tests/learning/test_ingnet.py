"""INGnet (thesis Appendix A): allocation rule A.3, normalization A.1, gradient, growth."""

import math

import numpy as np
import pytest

from standup.learning.ingnet import INGnet, INGnetParams


def _net(mu=(1.0, 2.0), e_max=0.0, a_min=0.4, n_outputs=1, capacity=2) -> INGnet:
    params = INGnetParams(mu=mu, e_max=e_max, a_min=a_min, initial_capacity=capacity)
    return INGnet(params, n_outputs)


def test_thesis_units_are_converted_to_radians():
    p = INGnetParams.from_thesis_units()
    assert p.mu[:3] == pytest.approx((0.035 * 180 / math.pi,) * 3)
    assert p.mu[3:] == pytest.approx((0.0087 * 180 / math.pi,) * 3)
    # One radius (1/mu) in degrees is the same angle whichever unit the state is in.
    assert math.degrees(1.0 / p.mu[0]) == pytest.approx(1.0 / 0.035)
    assert (p.e_max, p.a_min) == (0.0, 0.4)


def test_empty_network_outputs_zero_and_allocates_on_nonzero_target():
    net = _net()
    assert net.output([0.3, 0.1]).tolist() == [0.0]
    assert net.activations([0.3, 0.1]).shape == (0,)
    assert not net.maybe_allocate([0.0, 0.0], [0.0])  # error 0 is not > e_max = 0
    assert net.maybe_allocate([0.0, 0.0], [1.5])
    assert net.n_units == 1
    assert net.centres.tolist() == [[0.0, 0.0]]
    assert net.scales.tolist() == [[1.0, 2.0]]
    assert net.weights.tolist() == [[1.5]]


def test_allocation_needs_both_large_error_and_low_activation():
    net = _net(mu=(1.0, 1.0), e_max=0.1, a_min=0.4)
    assert net.maybe_allocate([0.0, 0.0], [1.0])
    # a_1 = exp(-0.5) = 0.61 >= a_min: no unit however large the error.
    near = [0.5, 0.5]
    assert net.max_activation(near) == pytest.approx(math.exp(-0.5))
    assert not net.maybe_allocate(near, [100.0])
    # a_1 = exp(-1.0) = 0.37 < a_min but the error |1.0 - 1.05| <= e_max: no unit.
    far = [1.0, 0.0]
    assert net.max_activation(far) == pytest.approx(math.exp(-1.0))
    assert not net.maybe_allocate(far, [1.05])
    assert net.n_units == 1
    # Both conditions: allocated, with w = y_hat, c = x.
    assert net.maybe_allocate(far, [-2.0])
    assert net.n_units == 2
    assert net.centres[1].tolist() == far
    assert net.weights[1].tolist() == [-2.0]


def test_vector_output_error_is_the_largest_component():
    net = _net(mu=(1.0, 1.0), e_max=0.5, n_outputs=2)
    assert net.maybe_allocate([0.0, 0.0], [1.0, 0.0])
    assert not net.maybe_allocate([5.0, 0.0], [1.4, 0.4])  # both components within 0.5
    assert net.maybe_allocate([5.0, 0.0], [1.0, 0.6])  # second component off by 0.6


def test_new_unit_with_current_output_leaves_output_at_x_unchanged():
    net = _net(mu=(1.0, 1.0), e_max=0.0)
    net.maybe_allocate([0.0, 0.0], [1.0])
    net.maybe_allocate([3.0, 0.0], [-1.0])
    x = [1.0, 2.0]
    assert net.max_activation(x) < 0.4
    y = net.output(x)
    assert net.maybe_allocate(x, y + 1e-9)
    np.testing.assert_allclose(net.output(x), y, atol=1e-8)


def test_activations_sum_to_one_and_output_is_weighted_sum():
    rng = np.random.default_rng(0)
    net = _net(mu=(0.7, 1.3), n_outputs=3)
    for _ in range(40):
        net.maybe_allocate(rng.uniform(-5, 5, 2), rng.normal(size=3))
    assert net.n_units > 5
    for x in rng.uniform(-6, 6, (20, 2)):
        b = net.activations(x)
        assert b.sum() == pytest.approx(1.0, abs=1e-12)
        assert np.all(b >= 0.0)
        np.testing.assert_allclose(net.output(x), b @ net.weights, rtol=1e-12)
        # Direct evaluation of A.1-A.2 where nothing underflows.
        a = np.exp(-np.sum(((x - net.centres) * net.scales) ** 2, axis=1))
        np.testing.assert_allclose(b, a / a.sum(), rtol=1e-9)


def test_far_away_input_is_well_defined_and_picks_nearest_unit():
    net = _net(mu=(1.0, 1.0))
    net.maybe_allocate([0.0, 0.0], [1.0])
    net.maybe_allocate([10.0, 0.0], [2.0])
    x = [1e4, 0.0]  # every a_k underflows to exactly 0
    assert net.max_activation(x) == 0.0
    b = net.activations(x)
    assert np.all(np.isfinite(b))
    np.testing.assert_allclose(b, [0.0, 1.0])
    assert net.output(x).tolist() == pytest.approx([2.0])
    assert np.all(np.isfinite(net.gradient(x)))


def test_gradient_matches_central_differences():
    rng = np.random.default_rng(1)
    net = _net(mu=(0.8, 1.5), n_outputs=2)
    for _ in range(30):
        net.maybe_allocate(rng.uniform(-3, 3, 2), rng.normal(size=2))
    h = 1e-6
    for x in rng.uniform(-3.5, 3.5, (10, 2)):
        g = net.gradient(x)
        assert g.shape == (2, 2)
        for i in range(2):
            dx = np.zeros(2)
            dx[i] = h
            fd = (net.output(x + dx) - net.output(x - dx)) / (2 * h)
            np.testing.assert_allclose(g[:, i], fd, rtol=1e-5, atol=1e-7)


def test_growth_by_doubling_keeps_units_and_weights_view_is_writable():
    net = _net(mu=(1.0, 1.0), capacity=1)
    for i in range(9):
        assert net.maybe_allocate([3.0 * i, 0.0], [float(i) + 0.5])
    assert net.n_units == 9
    assert net.weights[:, 0].tolist() == [float(i) + 0.5 for i in range(9)]
    assert net.centres[:, 0].tolist() == [3.0 * i for i in range(9)]
    net.weights[4, 0] = 40.0
    assert net.output([12.0, 0.0])[0] == pytest.approx(40.0, rel=1e-3)


def test_from_arrays_round_trip_and_refuses_bad_shapes():
    net = _net(mu=(1.0, 1.0), n_outputs=2)
    net.maybe_allocate([0.0, 0.0], [1.0, 2.0])
    net.maybe_allocate([2.0, 1.0], [3.0, 4.0])
    copy = INGnet.from_arrays(net.params, net.centres, net.scales, net.weights)
    x = [0.7, 0.2]
    assert copy.output(x).tolist() == net.output(x).tolist()
    with pytest.raises(ValueError, match="shape"):
        INGnet.from_arrays(net.params, np.zeros((2, 3)), np.ones((2, 3)), np.zeros((2, 2)))


def test_bad_inputs_are_refused():
    net = _net()
    with pytest.raises(ValueError, match="shape"):
        net.output([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="y_hat"):
        net.maybe_allocate([0.0, 0.0], [float("nan")])
    with pytest.raises(ValueError, match="mu"):
        INGnetParams(mu=(1.0, -1.0))
    with pytest.raises(ValueError, match="a_min"):
        INGnetParams(mu=(1.0,), a_min=0.0)


def test_explicit_error_allocates_without_changing_the_output():
    net = INGnet(INGnetParams(mu=(1.0, 1.0), e_max=0.1, a_min=0.4))
    net.maybe_allocate([0.0, 0.0], [2.0])
    far = [4.0, 0.0]
    before = net.output(far)
    # a TD-like error above e_max, weight = the present output: resolution, no jump
    assert not net.maybe_allocate(far, before, error=0.05)
    assert net.maybe_allocate(far, before, error=0.5)
    np.testing.assert_allclose(net.output(far), before)
    assert net.n_units == 2


def test_remembered_basis_follows_new_units_and_weights_and_is_not_shared():
    net = _net(capacity=1)
    x = np.array([0.3, -0.2])
    net.maybe_allocate([0.0, 0.0], [1.0])
    net.maybe_allocate([2.0, 0.0], [3.0])
    b = net.activations(x)
    y = net.output(x)
    assert y[0] == pytest.approx(b @ np.array([1.0, 3.0]))
    b[:] = 0.0                                     # the caller's copy, not the remembered basis
    assert net.output(x)[0] == pytest.approx(y[0])
    net.weights[:, 0] = [5.0, 7.0]                 # new weights, same basis
    assert net.output(x)[0] == pytest.approx(net.activations(x) @ np.array([5.0, 7.0]))
    assert net.maybe_allocate([1.0, 1.2], [0.0])   # a third unit (growth past capacity)
    fresh = _net(capacity=8)
    for c, w in zip(net.centres, net.weights):
        fresh.maybe_allocate(c, w)
    assert net.n_units == fresh.n_units == 3
    np.testing.assert_array_equal(net.activations(x), fresh.activations(x))
    np.testing.assert_array_equal(net.output(x), fresh.output(x))
    assert net.activations(x).shape == (3,)
