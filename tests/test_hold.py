"""The hold certificate against the exact discretisation of the held loop: the 1-D stability
region, the test values of docs/stability.md, the discrete energy identities, and soundness of
the closed-form conditions over thousands of random parameter sets."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize

from imogic_jax import hold, policy, small_cholesky, symmetric_eigenvalues

MASS, PERIOD, STIFFNESS = 2.04, 0.01, 3300.0  # the block, 100 Hz, the learned Task 1 stiffness


def spring_damper(stiffness, damping) -> policy.IMogicParams:
    dim = np.shape(stiffness)[-1]
    return policy.IMogicParams(np.asarray(stiffness, float), np.asarray(damping, float), np.zeros((0, dim, dim)),
                               np.zeros((0, dim, dim)), np.zeros((0, dim)), np.zeros(0))


def rotation(angle: float) -> np.ndarray:
    return np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])


def example_pair(angle: float) -> policy.IMogicParams:
    """S0 = diag(3300, 1), D0 = R(angle) diag(150, 0.1) R^T: the learned Task 1 policies' shape."""
    return spring_damper(np.diag([STIFFNESS, 1.0]), rotation(angle) @ np.diag([150.0, 0.1]) @ rotation(angle).T)


def radius(params, period=PERIOD, inertia=None, **options) -> float:
    inertia = MASS * np.eye(2) if inertia is None else inertia
    return float(hold.held_radius(params.base_stiffness, params.base_damping, inertia, period, **options))


def random_spd(rng, dim, low, high):
    q, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    return (q * np.exp(rng.uniform(np.log(low), np.log(high), dim))) @ q.T


# -- the held loop in 1-D ------------------------------------------------------------------------


def test_the_zoh_map_of_a_mass_has_the_closed_form():
    """With y = T v, a = k T^2 / m, b = d T / m: x+ = (1 - a/2) x + (1 - b/2) y, y+ = -a x + (1 - b) y."""
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(200):
        mass, period, k, d = rng.uniform(0.1, 10), rng.uniform(1e-3, 0.1), rng.uniform(0, 1e4), rng.uniform(0, 500)
        a, b = k * period**2 / mass, d * period / mass
        held = hold.held_loop([[k]], [[d]], [[mass]], period)
        scale = np.diag([1.0, period])  # (s, v) -> (x, y)
        closed = np.array([[1 - a / 2, 1 - b / 2], [-a, 1 - b]])
        error = np.max(np.abs(scale @ held @ np.linalg.inv(scale) - closed))
        worst = max(worst, error / max(1.0, np.abs(closed).max()))
    assert worst < 1e-12


@pytest.mark.parametrize("substeps", [None, 1, 2, 5, 20])
def test_the_one_dimensional_stability_region(substeps):
    """ZOH: stable iff a > 0 and a/2 < b < 2 (Jury); n substeps: a (n-1)/(2n) < b < 2 - a/(2n).

    With m = T = 1, a and b are the stiffness and damping; the held map is affine in the gains,
    A = F - G [a b], so the 300 x 300 grid's maps are formed from `held_loop` at two gains.
    """
    free = hold.held_loop([[0.0]], [[0.0]], [[1.0]], 1.0, substeps=substeps)
    forced = free - hold.held_loop([[1.0]], [[0.0]], [[1.0]], 1.0, substeps=substeps)  # G [1 0]
    a, b = np.meshgrid(np.linspace(0.01, 6.0, 300), np.linspace(0.0, 3.0, 300), indexing="ij")
    maps = free - forced[:, :1] * np.stack([a, b], axis=-1)[..., None, :]  # (300, 300, 2, 2)
    radii = np.max(np.abs(np.linalg.eigvals(maps)), axis=-1)
    n = substeps
    low, high = (a / 2, 2.0) if n is None else (a * (n - 1) / (2 * n), 2.0 - a / (2 * n))
    clear = np.abs(radii - 1.0) > 1e-9  # off the boundary
    assert clear.sum() > 80_000
    np.testing.assert_array_equal((radii < 1.0)[clear], ((low < b) & (b < high))[clear])
    single = float(hold.held_radius([[a[100, 50]]], [[b[100, 50]]], [[1.0]], 1.0, substeps=substeps))
    assert single == pytest.approx(radii[100, 50], rel=1e-12)


def simulate_held_loop(stiffness, damping, inertia, period, num_periods, substeps=2000):
    """Fine semi-implicit Euler of M sdd = u with u = -S s - D sd held over each period."""
    dim = len(stiffness)
    s, sd = np.ones(dim) / np.sqrt(dim), np.zeros(dim)
    dt = period / substeps
    inverse = np.linalg.inv(inertia)
    for _ in range(num_periods):
        u = -stiffness @ s - damping @ sd
        for _ in range(substeps):
            sd = sd + dt * inverse @ u
            s = s + dt * sd
    return np.linalg.norm(np.concatenate([s, sd]))


@pytest.mark.parametrize(
    "stiffness,damping,mass,period,stable",
    [
        (100.0, 2 * np.sqrt(100.0 * 2.0), 2.0, 0.01, True),  # a soft critically damped spring
        (1e4, 10.0, 2.0, 0.01, False),  # stiff and lightly damped: the hold injects energy
        (100.0, 500.0, 2.0, 0.01, False),  # damping * dt / m = 2.5 > 2: the held damper overshoots
        (1e4, 10.0, 2.0, 0.001, True),  # the same stiff spring held ten times shorter
    ],
)
def test_the_radius_tells_whether_a_finely_simulated_held_loop_grows(stiffness, damping, mass, period, stable):
    matrices = [np.eye(2) * value for value in (stiffness, damping, mass)]
    value = float(hold.held_radius(*matrices, period))
    assert (value < 1.0) == stable, value
    if not stable:
        periods = 60
        growth = simulate_held_loop(*matrices, period, periods) ** (1.0 / periods)
        assert growth == pytest.approx(value, rel=0.05)


def boundary(function, low, high):
    return scipy.optimize.brentq(lambda d: function(d) - 1.0, low, high, xtol=1e-10)


@pytest.mark.parametrize(
    "substeps,plant,d_min,d_max",
    [(None, 0.0, 16.500, 408.0), (None, 1.0, 15.487, None), (5, 0.0, 13.200, 404.7), (5, 1.0, 12.187, None)],
)
def test_the_block_s_damping_bounds_at_100_hz(substeps, plant, d_min, d_max):
    def held(d):
        return radius(spring_damper([[STIFFNESS]], [[d]]), inertia=[[MASS]], substeps=substeps,
                      plant_damping=[[plant]])

    assert boundary(held, 5.0, 100.0) == pytest.approx(d_min, abs=6e-4)
    if d_max is not None:
        assert boundary(held, 300.0, 500.0) == pytest.approx(d_max, abs=0.06)


# -- the example pair ------------------------------------------------------------------------


def test_the_example_pair_turns_unstable_as_the_damping_turns_away_from_the_stiff_axis():
    assert radius(example_pair(0.0)) == pytest.approx(0.999767, abs=1e-6)
    assert radius(example_pair(np.pi / 2)) == pytest.approx(1.039419, abs=1e-6)
    with_plant = dict(substeps=5, plant_damping=np.eye(2))
    assert radius(example_pair(np.pi / 2), **with_plant) == pytest.approx(1.029114, abs=1e-6)
    crossing = scipy.optimize.brentq(lambda deg: radius(example_pair(np.radians(deg))) - 1.0, 30, 80)
    assert crossing == pytest.approx(57.02, abs=0.01)
    crossing = scipy.optimize.brentq(lambda deg: radius(example_pair(np.radians(deg)), **with_plant) - 1.0, 30, 80)
    assert crossing == pytest.approx(61.16, abs=0.01)
    # The closed-form lower bound D0 > (T/2) S0 at the period itself stops at 4.11 degrees.
    exact = hold.make_hold_spec(PERIOD, np.eye(2) / MASS, MASS * np.eye(2))

    def ratio(deg):
        return float(hold.certificate(example_pair(np.radians(deg)), exact).local_ratio)

    assert scipy.optimize.brentq(lambda deg: ratio(deg) - 1.0, 0.1, 30) == pytest.approx(4.11, abs=0.01)


def test_the_first_tick_from_rest():
    """From rest a held spring raises V by a^2/4 per axis in one exact tick; MuJoCo's substeps lower it."""
    params = spring_damper([[STIFFNESS]], [[150.0]])
    for substeps, expected in ((None, 0.00654), (5, -0.02293)):
        position, velocity = hold.held_loop(params.base_stiffness, params.base_damping, [[MASS]], PERIOD,
                                            substeps=substeps) @ np.array([1.0, 0.0])
        energy = 0.5 * MASS * velocity**2 + 0.5 * STIFFNESS * position**2
        assert energy / (0.5 * STIFFNESS) - 1.0 == pytest.approx(expected, abs=5e-6)


# -- the stiffness the hold sees at the goal ------------------------------------------------------


def component_example(attractor):
    return policy.IMogicParams(300.0 * np.eye(2), 12.0 * np.eye(2), 100.0 * np.eye(2)[None], np.zeros((1, 2, 2)),
                               np.array([attractor]), np.ones(1))


def test_the_hessian_of_phi_jumps_at_the_goal_to_h0():
    params = component_example([0.3, 0.0])
    np.testing.assert_allclose(hold.goal_stiffness(params), np.diag([2100.0, 300.0]))

    def hessian(s, step=1e-9):  # central differences of the analytic gradient, float64 NumPy
        columns = [(policy.potential_gradient(params, s + step * e) - policy.potential_gradient(params, s - step * e))
                   / (2 * step) for e in np.eye(2)]
        return np.stack(columns, axis=1)

    np.testing.assert_allclose(hessian(np.array([-1e-6, 0.0])), np.diag([2100.0, 300.0]), rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(hessian(np.array([1e-6, 0.0])), np.diag([300.0, 300.0]), rtol=1e-4, atol=1e-3)
    # The (S0, D0) radius misses it: 0.974 where the component is off, 1.013 where it is on.
    params = component_example([0.4, 0.0])
    radii = hold.goal_radii(params, MASS * np.eye(2), PERIOD)
    assert float(radii.inactive) == pytest.approx(0.974, abs=5e-4)
    assert float(radii.active) == pytest.approx(1.013, abs=5e-4)


# -- discrete energy identities ----------------------------------------------------------------


def test_the_discrete_energy_of_a_held_spring_damper_falls_by_the_exact_dissipation():
    """E_j = 1/2 sd^T (M - (T/2) D) sd + 1/2 s^T S s; E_{j+1} - E_j = -T vb^T (D - (T/2) S) vb."""
    rng = np.random.default_rng(1)
    worst = 0.0
    for dim in (2, 3, 6):
        for _ in range(20):
            stiffness, damping, inertia = (random_spd(rng, dim, *bounds) for bounds in ((1, 3e3), (0.1, 200), (0.5, 5)))
            loop = hold.held_loop(stiffness, damping, inertia, PERIOD)
            state = rng.normal(size=2 * dim)
            for _ in range(50):
                after = loop @ state
                (s, sd), (s1, sd1) = np.split(state, 2), np.split(after, 2)

                def energy(s, sd, inertia=inertia, damping=damping, stiffness=stiffness):
                    return 0.5 * sd @ (inertia - 0.5 * PERIOD * damping) @ sd + 0.5 * s @ stiffness @ s

                mean_velocity = (s1 - s) / PERIOD
                expected = -PERIOD * mean_velocity @ (damping - 0.5 * PERIOD * stiffness) @ mean_velocity
                change = energy(s1, sd1) - energy(s, sd)
                worst = max(worst, abs(change - expected) / max(abs(energy(s, sd)), 1e-300))
                state = after / np.linalg.norm(after)
    assert worst < 1e-10


def test_the_discrete_energy_identity_of_a_held_imogic_policy():
    """E_j = 1/2 sd^T M sd + Phi(s_j) - (T/4) sd^T Db_j sd; over a tick with the wrench held,
    E_{j+1} - E_j = -T vb^T Db_j vb + R_j - (T/4) sd_{j+1}^T (Db_{j+1} - Db_j) sd_{j+1},
    R_j = Phi(s_{j+1}) - Phi(s_j) - grad Phi(s_j)^T Ds_j."""
    rng = np.random.default_rng(2)
    mass = MASS * np.eye(2)
    augmented = np.zeros((6, 6))
    augmented[:2, 2:4], augmented[2:4, 4:] = np.eye(2), np.linalg.inv(mass)
    transition = scipy.linalg.expm(augmented * PERIOD)
    worst = 0.0
    for _ in range(20):
        params = policy.IMogicParams(random_spd(rng, 2, 10, 500), random_spd(rng, 2, 2, 20),
                                     np.stack([random_spd(rng, 2, 1, 200) for _ in range(2)]),
                                     np.stack([random_spd(rng, 2, 0.1, 5) for _ in range(2)]),
                                     rng.normal(scale=0.2, size=(2, 2)), rng.uniform(0.5, 5, 2))
        s, sd = rng.normal(scale=0.3, size=2), np.zeros(2)

        def energy(s, sd, params=params):
            _, damping = policy.impedance(params, s)
            return 0.5 * sd @ mass @ sd + policy.potential(params, s) - 0.25 * PERIOD * sd @ damping @ sd

        for _ in range(100):
            u = policy.wrench(params, s, sd)
            step = transition[:2, 2:4] @ sd + transition[:2, 4:] @ u
            s1, sd1 = s + step, transition[2:4, 2:4] @ sd + transition[2:4, 4:] @ u
            _, damping = policy.impedance(params, s)
            _, damping1 = policy.impedance(params, s1)
            mean_velocity = step / PERIOD
            remainder = policy.potential_difference(params, s, step) - policy.potential_gradient(params, s) @ step
            expected = (-PERIOD * mean_velocity @ damping @ mean_velocity + remainder
                        - 0.25 * PERIOD * sd1 @ (damping1 - damping) @ sd1)
            worst = max(worst, abs(energy(s1, sd1) - energy(s, sd) - expected) / policy.potential(params, s))
            s, sd = s1, sd1
    assert worst < 1e-10


# -- soundness of the closed-form certificate ---------------------------------------------------------


def random_policy(rng, dim, num_components, *, near_boundary=False):
    """A random set; `near_boundary`: D0 about T S0 / 2 (the lower bound of (C2l)) plus a random
    SPD part, so that a good share lands close to the certified set's edge."""
    def components(low, high):
        return np.array([random_spd(rng, dim, low, high) for _ in range(num_components)]).reshape(-1, dim, dim)

    stiffness = random_spd(rng, dim, 1.0, 5e3)
    damping = (rng.uniform(0.4, 1.0) * PERIOD * stiffness + random_spd(rng, dim, 0.1, 30.0) if near_boundary
               else random_spd(rng, dim, 0.1, 300.0))
    return policy.IMogicParams(
        stiffness, damping, components(0.1, 500.0), components(0.01, 50.0),
        rng.normal(scale=0.05 if near_boundary else 0.1, size=(num_components, dim)),
        np.exp(rng.uniform(-3, 3, num_components)))


@pytest.fixture(params=["cpu", "accelerator"])
def linear_algebra(request, monkeypatch):
    """The stability checks' linear algebra as on a CPU (LAPACK) or as on a GPU (Jacobi's
    eigenvalues, written-out Cholesky factors and whitening)."""
    accelerator = request.param == "accelerator"
    monkeypatch.setattr(symmetric_eigenvalues, "default_method", lambda: "jacobi" if accelerator else "lapack")
    monkeypatch.setattr(small_cholesky, "default_method", lambda: "unrolled" if accelerator else "lapack")
    return request.param


@pytest.mark.usefixtures("linear_algebra")
@pytest.mark.parametrize("dim", [2, 3, 6])
def test_the_certificate_never_certifies_an_unstable_held_loop(dim):
    """Over random sets (spanning stiffnesses 1-5000 N/m, dampings 0.1-300 N s/m, masses
    0.5-20 kg, half of them near the edge of the certified set): every certified set has held
    radius < 1 on both sides of the goal, with the exact hold and with MuJoCo's substeps, at the
    period it is certified for and below (a certificate at 2 T covers 2 T). The certificate is
    jitted, as the sampler runs it (JAX's float32); the eager call, as a checkpoint's load runs
    it, gives the same ratios (test_the_certificate_is_the_same_in_jax_float32_and_numpy_float64)."""
    certificate = jax.jit(hold.certificate)
    rng = np.random.default_rng(dim)
    certified = 0
    for trial in range(1000):
        inertia = random_spd(rng, dim, 0.5, 20.0)
        period = PERIOD * (1 + trial % 2)
        spec = hold.make_hold_spec(period, np.linalg.inv(inertia), inertia, physics_step=0.002)
        params = random_policy(rng, dim, trial % 3, near_boundary=trial % 4 >= 2)
        if not bool(certificate(params, spec).certified):
            continue
        certified += 1
        for hold_period in (period, period / 2):
            for substeps in (None, round(hold_period / 0.002)):
                radii = hold.goal_radii(params, inertia, hold_period, substeps=substeps)
                assert max(float(radii.inactive), float(radii.active)) < 1.0, (trial, hold_period, substeps)
    print(f"D = {dim}: {certified} of 1000 random sets certified, none unstable")
    assert certified >= 100


@pytest.mark.usefixtures("linear_algebra")
def test_the_certificate_is_the_same_in_jax_float32_and_numpy_float64():
    rng = np.random.default_rng(7)
    inertia = random_spd(rng, 2, 1.0, 3.0)
    spec = hold.make_hold_spec(PERIOD, np.linalg.inv(inertia), inertia, physics_step=0.002)
    params = [random_policy(rng, 2, 2) for _ in range(64)]
    batch = jax.tree.map(lambda *leaves: jnp.asarray(np.stack(leaves), jnp.float32), *params)
    jax_result = jax.jit(jax.vmap(lambda p: hold.certificate(p, spec)))(batch)
    spec64 = hold.HoldSpec(*(np.asarray(leaf, np.float64) for leaf in spec))
    for index, member in enumerate(params):
        numpy_result = hold.certificate(member, spec64)
        eager_result = hold.certificate(jax.tree.map(lambda leaf: jnp.asarray(leaf, jnp.float32), member), spec)
        for name in ("kappa", "local_ratio", "local_kappa"):
            np.testing.assert_allclose(getattr(jax_result, name)[index], getattr(numpy_result, name), rtol=1e-4)
            np.testing.assert_allclose(getattr(jax_result, name)[index], getattr(eager_result, name), rtol=1e-5)
        close = any(abs(float(getattr(numpy_result, n)) - 1 + hold.CERTIFICATE_TOLERANCE) < 1e-4
                    for n in ("kappa", "local_ratio", "local_kappa"))  # at the edge a rounding may decide
        assert bool(jax_result.certified[index]) == bool(numpy_result.certified) or close
        assert bool(jax_result.certified[index]) == bool(eager_result.certified) or close


def test_every_product_of_the_certificate_asks_for_full_float32_precision():
    """On a GPU, a float32 product left at JAX's default precision may run in TensorFloat-32,
    whose error (about 1e-3) is as large as the certificate's margin."""
    rng = np.random.default_rng(8)
    inertia = random_spd(rng, 2, 1.0, 3.0)
    spec = hold.make_hold_spec(PERIOD, np.stack([np.linalg.inv(inertia)] * 3), inertia, physics_step=0.002)
    params = jax.tree.map(lambda leaf: jnp.asarray(leaf, jnp.float32), random_policy(rng, 2, 2))
    program = jax.jit(lambda p: hold.certificate(p, spec)).lower(params).as_text()
    products = [line for line in program.splitlines() if "dot_general" in line]
    assert len(products) >= 4, program
    for line in products:
        assert "precision = [HIGHEST, HIGHEST]" in line, line


def test_held_radius_under_jit_and_vmap_runs_on_the_host():
    pairs = [example_pair(angle) for angle in (0.0, np.pi / 2)]
    stiffness = jnp.asarray(np.stack([p.base_stiffness for p in pairs]), jnp.float32)
    damping = jnp.asarray(np.stack([p.base_damping for p in pairs]), jnp.float32)
    radii = jax.jit(jax.vmap(lambda s, d: hold.held_radius(s, d, MASS * jnp.eye(2), PERIOD)))(stiffness, damping)
    np.testing.assert_allclose(radii, [0.999767, 1.039419], atol=1e-5)


@pytest.mark.parametrize(
    "arguments,message",
    [
        (dict(period=0.0), "hold period"),
        (dict(period=float("nan")), "hold period"),
        (dict(upper_period=0.005), "upper hold period"),
        (dict(physics_step=-1.0), "physics step"),
        (dict(mobilities=-np.eye(2)), "mobilities"),
        (dict(goal_inertia=np.ones((2, 2))), "goal inertia"),
        (dict(goal_inertia=np.eye(3)), "mobilities"),
    ],
)
def test_bad_hold_specs_are_refused_naming_the_value(arguments, message):
    values = dict(period=PERIOD, mobilities=np.eye(2), goal_inertia=np.eye(2)) | arguments
    period, mobilities, inertia = values.pop("period"), values.pop("mobilities"), values.pop("goal_inertia")
    with pytest.raises(ValueError, match=message):
        hold.make_hold_spec(period, mobilities, inertia, **values)
