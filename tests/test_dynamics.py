"""Rod dynamics (4.3) by implicit time steps through the static core, against
Euler–Bernoulli's natural frequencies, the static model and finite differences."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ctr_jax as cj
from ctr_jax.dynamics import BDFAlpha, DynamicRod, simulate

# The cantilever of robots/cantilever.toml as a Cosserat rod of steel.
DYN = DynamicRod.from_material(0.5, 2e-3, 200e9, 7800.0, poisson_ratio=0.3)
TIP = cj.Load(tip_force=(0.01, 0.0, 0.0))


def _peak(x, dt, f0):
    """The spectral peak near f0 (Hann window, zero padding, parabolic interpolation)."""
    x = x - x.mean()
    n = x.size
    F = np.abs(np.fft.rfft(x * np.hanning(n), 16 * n))
    fr = np.fft.rfftfreq(16 * n, dt)
    band = (fr > 0.7 * f0) & (fr < 1.3 * f0)
    i = int(np.argmax(np.where(band, F, 0.0)))
    a, b, c = np.log(F[i - 1 : i + 2])
    return fr[i] + 0.5 * (a - c) / (a - 2 * b + c) * (fr[1] - fr[0])


def test_bdf_alpha_coefficients():
    for alpha in (0.0, -0.3, -0.5):
        s = BDFAlpha(1e-3, alpha)
        # Exact for linear functions of time: y = t gives y_t = 1 from y(0), y(-dt), y(-2dt).
        assert math.isclose(s.c0 + s.c1 + s.c2, 0.0, abs_tol=1e-9)
        assert math.isclose(-s.c1 * 1e-3 - 2 * s.c2 * 1e-3 + s.d1, 1.0, rel_tol=1e-12)
    trapezoid = BDFAlpha(1e-3, -0.5)
    assert trapezoid.c2 == 0.0 and trapezoid.d1 == -1.0
    with pytest.raises(ValueError, match="alpha"):
        BDFAlpha(1e-3, 0.2)
    with pytest.raises(ValueError, match="dt"):
        BDFAlpha(0.0)


def test_free_vibration_matches_euler_bernoulli_frequencies():
    """Released from the static shape under a small tip force: the tip trace's spectrum
    peaks at the first two clamped-free frequencies (5.67 Hz, 35.5 Hz) within 1 %."""
    dt = 7e-4
    tr = simulate(DYN, duration=2.0, dt=dt, initial_load=TIP, alpha=-0.3)
    assert bool(np.all(tr.converged)), f"{np.sum(~np.asarray(tr.converged))} steps failed"
    x = np.asarray(tr.tip_position[:, 0])
    for f_eb in DYN.natural_frequencies(2):
        f = _peak(x, dt, f_eb)
        assert abs(f / f_eb - 1) < 0.01, (f, f_eb)
    # The initial state is the static solution on the same grid.
    static = cj.solve(DYN.rod, None, TIP)
    np.testing.assert_allclose(tr.tip_position[0], static.tip_position, atol=2e-6)
    # No damping: BDF-α's numerical damping only; the energy stays within 5 % of its
    # initial value (mostly the second mode's, which BDF-α damps first).
    E = np.asarray(tr.total_energy[1:])
    assert np.all(np.abs(E - E[0]) < 0.05 * abs(E[0]))


def test_damped_rod_settles_to_the_static_solution():
    """A tip force applied suddenly to a Kelvin–Voigt damped rod: the motion overshoots
    and settles on the static model's equilibrium."""
    dyn = DynamicRod.from_material(0.5, 2e-3, 200e9, 7800.0, poisson_ratio=0.3,
                                   viscosity=2e9, gravity=(0.0, -9.81, 0.0))
    tr = simulate(dyn, duration=1.5, dt=2e-3, load=TIP, alpha=0.0)
    assert bool(np.all(tr.converged))
    assert bool(np.all(tr.result == cj.Result.successful))
    settled = np.asarray(tr.tip_position[-1])
    # Overshoot first (a dynamic response), then rest.
    x = np.asarray(tr.tip_position[:, 0])
    static = cj.solve(dyn.rod, None, TIP)
    assert x.max() > float(static.tip_position[0]) * 1.05
    assert float(np.linalg.norm(tr.velocity[-1], axis=-1).max()) < 1e-4  # from ~0.1 m/s
    # RK4 on the grid: the settled tip is the static model's (its own default
    # integrator) to well below a micrometre.
    np.testing.assert_allclose(settled, static.tip_position, atol=1e-6)


def test_trajectory_gradient_matches_finite_differences():
    """d(tip x at 20 ms)/d(tip force) through every implicit step (forward mode: one
    parameter; reverse mode works too, at several times the compile time)."""

    def tip_x(fx):
        tr = simulate(DYN, duration=0.02, dt=1e-3, load=cj.Load(tip_force=jnp.stack(
            [fx, jnp.zeros_like(fx), jnp.zeros_like(fx)])))
        return tr.tip_position[-1, 0]

    g = jax.jacfwd(tip_x)(jnp.asarray(0.01))
    h = 1e-4
    fd = (tip_x(jnp.asarray(0.01 + h)) - tip_x(jnp.asarray(0.01 - h))) / (2 * h)
    assert float(g) > 0
    np.testing.assert_allclose(float(g), float(fd), rtol=1e-5)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="density"):
        DynamicRod.from_material(0.5, 2e-3, 200e9, -1.0, poisson_ratio=0.3)
    with pytest.raises(ValueError, match="steps"):
        simulate(DYN, duration=0.01, dt=1e-3, steps=1)
    with pytest.raises(ValueError, match="shorter than one step"):
        simulate(DYN, duration=1e-4, dt=1e-3)
    with pytest.raises(TypeError, match="Load"):
        simulate(DYN, duration=0.01, dt=1e-3, load="up")


def test_shooting_stretches_follow_the_step():
    """Single shooting where the whole rod spans at most BLOCK_LENGTH_RATIO decay
    lengths of the step, else the fewest stretches (dividing the grid) that do; single
    shooting asked for below its floor, and a grid too coarse to cut, are refused."""
    from ctr_jax.dynamics import (
        BLOCK_LENGTH_RATIO,
        MAX_LENGTH_RATIO,
        min_time_step,
        shooting_blocks,
        shooting_length_ratio,
    )

    dt = min_time_step(DYN)
    assert math.isclose(shooting_length_ratio(DYN, BDFAlpha(dt)), MAX_LENGTH_RATIO,
                        rel_tol=1e-9)
    assert shooting_blocks(DYN, BDFAlpha(0.1), 40) == 1
    for step in (2e-3, 7e-4, 1e-4):
        ratio = shooting_length_ratio(DYN, BDFAlpha(step))
        m = shooting_blocks(DYN, BDFAlpha(step), 40)
        assert 40 % m == 0 and ratio / m <= BLOCK_LENGTH_RATIO
        assert m == 1 or ratio / max(d for d in range(1, m) if 40 % d == 0) > BLOCK_LENGTH_RATIO
    with pytest.raises(ValueError, match="use blocks >= 2"):
        simulate(DYN, duration=0.01, dt=0.9 * dt, blocks=1)
    with pytest.raises(ValueError, match="must divide"):
        simulate(DYN, duration=0.01, dt=dt, blocks=3)
    with pytest.raises(ValueError, match="too small for this grid"):
        simulate(DYN, duration=0.01, dt=1e-7, steps=4)


def _peaks(tr):
    """Times and heights of the positive peaks of the tip's x about its late mean."""
    x = np.asarray(tr.tip_position[:, 0])
    t = np.asarray(tr.t)
    x = x - x[x.size // 2:].mean()
    i = np.where((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]) & (x[1:-1] > 0))[0] + 1
    return t[i], x[i]


def test_energy_over_a_hundred_periods_near_the_conservative_setting():
    """No damping, BDF-α at α = −0.45 (near the trapezoidal rule's −0.5): over 100
    periods of the first mode (17.7 s, 11,800 steps of 1.5 ms) the total energy never
    rises above its initial value and loses less than 3.5 % (measured: 2.9 %; 3.3 % at
    α = −0.4), BDF-α's numerical damping, mostly of the higher modes."""
    tr = simulate(DYN, duration=17.7, dt=1.5e-3, initial_load=TIP, alpha=-0.45, steps=20)
    assert bool(np.all(tr.converged))
    E = np.asarray(tr.total_energy[1:])
    assert np.all(E <= E[0] * (1 + 1e-9))
    assert (E[0] - E[-1]) / E[0] < 0.035


def test_kelvin_voigt_damping_decays_at_its_modal_rate():
    """Kelvin–Voigt damping μ gives mode n the decay rate $σ_n = μ ω_n^2 / (2E)$
    (modal damping proportional to stiffness): the first mode's envelope, less the
    scheme's own decay without damping, decays at that rate within 2 % (measured
    −0.5 %)."""
    mu = 2e8
    damped = DynamicRod.from_material(0.5, 2e-3, 200e9, 7800.0, poisson_ratio=0.3,
                                      viscosity=mu)
    rates = []
    for dyn in (DYN, damped):
        tp, xp = _peaks(simulate(dyn, duration=3.0, dt=1.5e-3, initial_load=TIP,
                                 alpha=-0.4, steps=20))
        rates.append(-np.polyfit(tp, np.log(xp), 1)[0])
    w1 = 2 * math.pi * DYN.natural_frequencies(1)[0]
    predicted = mu * w1**2 / (2 * 200e9)
    assert abs(rates[0]) < 0.01 * predicted
    assert abs((rates[1] - rates[0]) / predicted - 1) < 0.02, (rates, predicted)


def test_linear_momentum_balance_of_the_whole_rod():
    """$\\frac{d}{dt}\\int_0^\\ell \\rho A\\, p_t\\, ds = F_\\ell + \\int_0^\\ell f\\, ds - n(0)$:
    under a smoothly applied tip force and its own weight, the rod's momentum (Simpson
    over the nodes, central differences in time) changes at the rate of the net
    external force, tip load, weight and base reaction, within 0.5 % of that rate's
    peak (measured 0.30 % at 2 ms, 0.16 % at 1.5 ms: second order in the step)."""
    dyn = DynamicRod.from_material(0.5, 2e-3, 200e9, 7800.0, poisson_ratio=0.3,
                                   gravity=(0.0, -9.81, 0.0))
    F = jnp.array([0.2, 0.0, 0.0])

    def load(t):
        return cj.Load(tip_force=F * 0.5 * (1 - jnp.cos(jnp.pi * jnp.minimum(t / 0.1, 1.0))))

    dt = 2e-3
    tr = simulate(dyn, duration=0.4, dt=dt, load=load, steps=20)
    assert bool(np.all(tr.converged))
    s, v = np.asarray(tr.s), np.asarray(tr.velocity)
    w = np.ones(s.size)
    w[1:-1:2], w[2:-1:2] = 4.0, 2.0
    P = float(dyn.mass_per_length) * (s[1] - s[0]) / 3 * np.einsum("j,kjd->kd", w, v)
    rate = (P[2:] - P[:-2]) / (2 * dt)
    t = jnp.asarray(tr.t[1:-1])
    force = np.asarray(jax.vmap(load)(t).tip_force) + 0.5 * np.asarray(
        dyn.rod.weight_per_length)[None, :] - np.asarray(tr.base_wrench[1:-1, :3])
    assert np.abs(rate).max() > 0.1
    assert np.abs(rate - force).max() < 5e-3 * np.abs(rate).max()
