"""The papers' Adam variant (ilc-prescribed-force Eqs. (28)–(32); dmp-trajectory-learning (30)–(34)).

Oracle: the equations evaluated by hand, step by step — a moment vector, a *scalar* second moment
``rho = p_r rho + (1 - p_r) g^T g`` and Kingma & Ba's bias correction with the power ``j``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.adam import AdamConfig, AdamState, adam_init, adam_step
from controller.errors import InputError, NumericalError, ShapeError

CFG = AdamConfig(lr=0.2, p_omega=0.3, p_rho=0.4, gamma=0.1)


def test_first_step_by_hand() -> None:
    p = np.array([1.0, -2.0, 0.5])
    g = np.array([0.3, -1.2, 2.0])
    new, st = adam_step(adam_init(3), p, g, CFG)
    omega = 0.7 * g  # (28) from omega_0 = 0
    rho = 0.6 * float(g @ g)  # (29) a scalar, from rho_0 = 0
    omega_hat = omega / (1 - 0.3)  # (30)
    rho_hat = rho / (1 - 0.4)  # (31)
    expect = p - 0.2 / math.sqrt(rho_hat + 0.1) * omega_hat  # (32)
    np.testing.assert_allclose(new, expect, rtol=1e-15, atol=0)
    assert st.j == 1
    np.testing.assert_allclose(st.omega, omega, rtol=1e-15)
    assert st.rho == pytest.approx(rho, rel=1e-15)
    assert isinstance(st.rho, float)


def test_three_steps_by_hand_use_the_power_j_in_the_bias_correction() -> None:
    rng = np.random.default_rng(3)
    p = rng.normal(size=4)
    grads = rng.normal(size=(3, 4))
    state, params = adam_init(4), p.copy()
    omega, rho, x = np.zeros(4), 0.0, p.copy()
    for j, g in enumerate(grads, start=1):
        params, state = adam_step(state, params, g, CFG)
        omega = 0.3 * omega + 0.7 * g
        rho = 0.4 * rho + 0.6 * float(g @ g)
        x = x - 0.2 / math.sqrt(rho / (1 - 0.4**j) + 0.1) * omega / (1 - 0.3**j)
        np.testing.assert_allclose(params, x, rtol=1e-14, atol=1e-15)
    assert state.j == 3
    # the correction without the power (as dmp-trajectory-learning prints it) would differ here
    x_wrong = p.copy()
    omega, rho = np.zeros(4), 0.0
    for g in grads:
        omega = 0.3 * omega + 0.7 * g
        rho = 0.4 * rho + 0.6 * float(g @ g)
        x_wrong = x_wrong - 0.2 / math.sqrt(rho / 0.6 + 0.1) * omega / 0.7
    assert np.abs(x_wrong - params).max() > 1e-3


def test_arguments_are_not_modified() -> None:
    state = AdamState(2, np.array([0.1, -0.2]), 0.3)
    p = np.array([1.0, 2.0])
    g = np.array([0.5, 0.5])
    copies = (state.omega.copy(), p.copy(), g.copy())
    new, new_state = adam_step(state, p, g, CFG)
    np.testing.assert_array_equal(state.omega, copies[0])
    np.testing.assert_array_equal(p, copies[1])
    np.testing.assert_array_equal(g, copies[2])
    assert state.j == 2 and state.rho == 0.3
    assert new is not p and new_state.omega is not state.omega


@pytest.mark.parametrize(
    ("cfg", "field"),
    [
        (AdamConfig(p_omega=1.0), "adam.p_omega"),
        (AdamConfig(p_omega=-0.1), "adam.p_omega"),
        (AdamConfig(p_rho=4.7), "adam.p_rho"),  # dmp-trajectory-learning's printed kappa_lambda
        (AdamConfig(gamma=0.0), "adam.gamma"),
        (AdamConfig(lr=-1.0), "adam.lr"),
    ],
)
def test_bad_hyper_parameters_raise_naming_the_field(cfg: AdamConfig, field: str) -> None:
    with pytest.raises(InputError, match=rf"^{field}:"):
        adam_step(adam_init(1), np.zeros(1), np.ones(1), cfg)


def test_bad_gradients_raise() -> None:
    with pytest.raises(ShapeError, match=r"^grad:"):
        adam_step(adam_init(2), np.zeros(2), np.ones(3), CFG)
    with pytest.raises(NumericalError, match=r"^grad:"):
        adam_step(adam_init(2), np.zeros(2), np.array([np.nan, 1.0]), CFG)


def test_adam_minimises_a_quadratic() -> None:
    """Convergence on a seeded problem: f(x) = |x - x*|^2 from a random start."""
    rng = np.random.default_rng(11)
    target = rng.normal(size=3)
    x, st = rng.normal(size=3) * 3, adam_init(3)
    cfg = AdamConfig(lr=0.05, p_omega=0.9, p_rho=0.999, gamma=1e-8)
    for _ in range(2000):
        x, st = adam_step(st, x, 2 * (x - target), cfg)
    np.testing.assert_allclose(x, target, atol=1e-3)
