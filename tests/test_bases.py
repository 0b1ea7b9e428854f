"""Value-function bases: polynomial, Gaussian RBF and fixed random-network features, and their config group."""

import pytest
import torch

from aac_torch.bases import Basis, MLPBasis, PolynomialBasis, RBFBasis
from aac_torch import compose
from aac_torch.errors import ConfigError
from aac_torch.experiment import build
from aac_torch.learning import Actor, Critic
from aac_torch.learning.critic import check_vanishes_at_goal

PAPER_WMR_TERMS = ["x1^2", "x2^2", "x3^2", "x1x2", "x2x3", "x1x3"]


def autograd_jacobian(basis, x):
    return torch.stack([torch.autograd.functional.jacobian(basis, x[k:k + 1])[0, :, 0, :] for k in range(len(x))])


@pytest.mark.parametrize("kwargs", [dict(terms=PAPER_WMR_TERMS), dict(degrees=[2]), dict(degrees=[2, 4]),
                                    dict(degrees=[3]), dict(terms=[[2, 1, 0], [0, 0, 5], [1, 1, 1]])])
def test_jacobian_matches_autograd(kwargs):
    torch.manual_seed(1)
    basis = PolynomialBasis(3, **kwargs)
    x = torch.randn(20, 3) * 2
    phi, jac = basis.features_and_jacobian(x)
    assert phi.shape == (20, basis.n_features) and jac.shape == (20, basis.n_features, 3)
    torch.testing.assert_close(jac, autograd_jacobian(basis, x), rtol=0, atol=1e-10)
    torch.testing.assert_close(basis.jacobian(x), jac, rtol=0, atol=0)


@pytest.mark.parametrize("n, kwargs", [(3, dict(terms=PAPER_WMR_TERMS)), (3, dict(degrees=[2])), (8, dict(degrees=[2])),
                                       (2, dict(terms=["x2^2", "x1x2"])), (4, dict(terms=[[0, 1, 0, 1]]))])
def test_quadratic_basis_as_one_matrix_product_equals_the_products(n, kwargs):
    """A basis of quadratic terms is evaluated as phi' = xbar @ D, phi = 1/2 phi' xbar; the general route of
    powers and products gives the same features and Jacobian (to rounding), and so does autograd."""
    basis = PolynomialBasis(n, **kwargs)
    assert basis.quadratic and basis.hessians.shape == (n, basis.n_features * n)
    x = torch.randn(30, n, generator=torch.Generator().manual_seed(4)) * 3
    phi, jac = basis.features_and_jacobian(x)
    general = PolynomialBasis(n, **kwargs)
    general.quadratic = False  # the products of powers, as every other basis
    phi_products, jac_products = general.features_and_jacobian(x)
    torch.testing.assert_close(phi, phi_products, rtol=1e-15, atol=0)
    torch.testing.assert_close(jac, jac_products, rtol=1e-15, atol=0)
    torch.testing.assert_close(basis(x), phi, rtol=0, atol=0)
    torch.testing.assert_close(jac, autograd_jacobian(basis, x), rtol=0, atol=1e-10)
    assert not PolynomialBasis(3, degrees=[2, 3]).quadratic and not PolynomialBasis(3, terms=["x1^2", "x2"]).quadratic


def test_paper_wmr_terms_are_read_as_written():
    basis = PolynomialBasis(3, terms=PAPER_WMR_TERMS)
    x = torch.tensor([[2.0, 3.0, 5.0]])
    torch.testing.assert_close(basis(x), torch.tensor([[4.0, 9.0, 25.0, 6.0, 15.0, 10.0]]))
    assert basis.feature_names() == PAPER_WMR_TERMS


def test_degree_order_is_documented_order():
    basis = PolynomialBasis(3, degrees=[2])
    assert basis.feature_names() == ["x1^2", "x1x2", "x1x3", "x2^2", "x2x3", "x3^2"]
    assert PolynomialBasis(8, degrees=[2]).n_features == 36
    assert PolynomialBasis(2, degrees=[2, 4]).n_features == 3 + 5


def test_quadratic_basis_vanishes_with_its_jacobian_at_zero():
    basis = PolynomialBasis(4, degrees=[2, 3])
    phi, jac = basis.features_and_jacobian(torch.zeros(1, 4))
    assert torch.count_nonzero(phi) == 0 and torch.count_nonzero(jac) == 0
    assert torch.isfinite(jac).all()


@pytest.mark.parametrize("terms", [["x4^2"], ["y1^2"], ["x1^"], ["x1 + x2"]])
def test_bad_terms_name_the_key(terms):
    with pytest.raises(ConfigError, match="^terms: expected"):
        PolynomialBasis(3, terms=terms)


def test_bad_degrees_name_the_key():
    with pytest.raises(ConfigError, match="^degrees: expected"):
        PolynomialBasis(3, degrees=[0])


@pytest.mark.parametrize("kwargs, key", [(dict(degrees=[2, 2]), "degrees"), (dict(terms=["x1x2", "x2x1"]), "terms"),
                                         (dict(terms=[[1, 1, 0], "x1x2"]), "terms")])
def test_a_feature_twice_is_refused_on_its_key(kwargs, key):
    """Two equal features: a basis whose Gamma and weights are not identifiable, a slip (degrees: [2, 2])."""
    with pytest.raises(ConfigError, match=f"^{key}: expected distinct features"):
        PolynomialBasis(3, **kwargs)


# --- every basis: the goal, the Jacobian, the calibration --------------------------------------------------------

ARCHITECTURES = {
    "polynomial": lambda n: PolynomialBasis(n, degrees=[2, 3]),
    "rbf_grid": lambda n: RBFBasis(n, layout="grid", counts=3, scale=2.0),
    "rbf_random": lambda n: RBFBasis(n, n_centres=40, symmetric=False, seed=3),
    "rbf_random_mirrored": lambda n: RBFBasis(n, n_centres=20, seed=3),
    "rbf_per_centre_widths": lambda n: RBFBasis(n, n_centres=20, symmetric=False,
                                                width=torch.linspace(0.6, 1.5, 20).tolist()),
    "mlp_tanh": lambda n: MLPBasis(n, hidden=[16, 40], activation="tanh"),
    "mlp_softplus": lambda n: MLPBasis(n, hidden=[40], activation="softplus",
                                       scale=torch.linspace(2.0, 3.0, n).tolist()),
    "mlp_sigmoid_uncalibrated": lambda n: MLPBasis(n, hidden=[8, 8], activation="sigmoid", calibrate=False),
    "mlp_silu": lambda n: MLPBasis(n, hidden=[40], activation="silu"),
    "mlp_sin": lambda n: MLPBasis(n, hidden=[40], activation="sin"),
}


@pytest.fixture(params=list(ARCHITECTURES), ids=list(ARCHITECTURES))
def basis3(request):
    return ARCHITECTURES[request.param](3)


def test_basis_vanishes_with_its_jacobian_at_the_goal(basis3):
    phi, jac = basis3.features_and_jacobian(torch.zeros(2, 3))
    assert phi.shape == (2, basis3.n_features) and jac.shape == (2, basis3.n_features, 3)
    assert phi.abs().max() <= 1e-12 and jac.abs().max() <= 1e-12  # rounding: batched products differ in the last bit
    check_vanishes_at_goal(basis3)  # what the critic checks


def test_basis_jacobian_matches_autograd(basis3):
    x = torch.randn(16, 3, generator=torch.Generator().manual_seed(2)) * 1.5
    phi, jac = basis3.features_and_jacobian(x)
    torch.testing.assert_close(jac, autograd_jacobian(basis3, x), rtol=0, atol=1e-10)
    torch.testing.assert_close(basis3(x), phi, rtol=0, atol=0)
    torch.testing.assert_close(basis3.jacobian(x), jac, rtol=0, atol=0)
    torch.testing.assert_close(basis3(x[5:6]), phi[5:6], rtol=0, atol=1e-14)  # rows are independent


def test_basis_is_second_order_at_the_goal(basis3):
    """phi_c = O(|x|^2): halving a small x divides every feature by 4 or more (8 for a cubic term)."""
    x = torch.tensor([[0.3, -0.2, 0.25]]) * 1e-3
    ratio = basis3(x / 2) / basis3(x)
    assert (ratio.abs() <= 0.25 + 1e-2).all()


CALIBRATED = {
    "rbf_default": lambda n: RBFBasis(n),
    "rbf_random": lambda n: RBFBasis(n, n_centres=40, symmetric=False),
    "rbf_grid": lambda n: RBFBasis(n, layout="grid", counts=3),
    "mlp_default": lambda n: MLPBasis(n),
    "mlp_tanh": lambda n: MLPBasis(n, hidden=[32, 64], activation="tanh"),
}


@pytest.mark.parametrize("name, n", [(name, n) for name in CALIBRATED for n in (3, 8) if (name, n) != ("rbf_grid", 8)])
def test_calibrated_features_sum_to_the_quadratic_monomials_at_the_goal(name, n):
    """The summed features have the Hessian I + 1 1^T at 0, that of the summed full quadratic monomial basis, so a
    broadcast initial weight starts both bases from the same V_hat near the goal (a grid of 3^8 is left out)."""
    basis = CALIBRATED[name](n)
    hessian = torch.autograd.functional.hessian(lambda x: basis(x[None]).sum(), torch.zeros(n))
    torch.testing.assert_close(hessian, torch.eye(n) + 1.0, rtol=0, atol=1e-8)
    x = torch.randn(4, n, generator=torch.Generator().manual_seed(5)) * 1e-5
    torch.testing.assert_close(basis(x).sum(-1), PolynomialBasis(n, degrees=[2])(x).sum(-1), rtol=1e-2, atol=0)


@pytest.mark.parametrize("n", [3, 8])
@pytest.mark.parametrize("make", [RBFBasis, MLPBasis], ids=["rbf", "mlp"])
def test_default_bases_start_from_a_bowl_over_the_paper_errors(make, n):
    """With every weight equal, the defaults give a V_hat within a factor of the summed quadratic monomials on the
    sphere |xbar| = 2.7 (the initial error of both paper experiments), not only near the goal."""
    x = torch.randn(500, n, generator=torch.Generator().manual_seed(0))
    x = 2.7 * x / x.norm(dim=1, keepdim=True)
    ratio = make(n)(x).sum(-1) / PolynomialBasis(n, degrees=[2])(x).sum(-1)
    assert 0.5 <= ratio.min() and ratio.max() <= 2.0


def test_uncalibrated_basis_keeps_the_raw_centred_features():
    raw = RBFBasis(2, layout="grid", counts=2, low=-1.0, high=1.0, width=0.5, scale=1.0, calibrate=False)
    x = torch.tensor([[0.4, -0.3]])
    gauss = torch.exp(-((x - raw.centres) ** 2).sum(-1) / (2 * 0.25))
    gauss0 = torch.exp(-(raw.centres ** 2).sum(-1) / (2 * 0.25))
    slope0 = gauss0[:, None] * raw.centres / 0.25  # d/dx exp(-|x - c|^2 / 2s^2) at x = 0
    torch.testing.assert_close(raw(x)[0], gauss - gauss0 - slope0 @ x[0], rtol=0, atol=1e-15)
    assert torch.equal(raw.gains, torch.ones(4))


def test_rbf_grid_and_box():
    box = dict(low=[-1.0, 0.0, -2.0], high=[1.0, 4.0, 2.0], calibrate=False)
    basis = RBFBasis(3, layout="grid", counts=[3, 2, 1], symmetric=False, **box)
    assert basis.n_features == 6
    grid = {(a, b, 0.0) for a in (-1.0, 0.0, 1.0) for b in (0.0, 4.0)}  # a count of 1: the midpoint
    assert {tuple(c) for c in basis.centres.tolist()} == grid
    # symmetric: the grid and the mirrors it lacks (a b = 0 row is its own mirror in the second coordinate)
    closed = RBFBasis(3, layout="grid", counts=[3, 2, 1], **box)
    assert closed.n_features == 9
    assert {tuple(c) for c in (closed.centres + 0.0).tolist()} == grid | {(-a, -b, 0.0) for a, b, _ in grid}
    torch.testing.assert_close(closed.centres[:6], basis.centres, rtol=0, atol=0)
    drawn = RBFBasis(3, n_centres=200, low=[-1.0, 0.0, 5.0], high=[1.0, 0.5, 6.0], seed=1, symmetric=False,
                     calibrate=False).centres
    assert (drawn >= torch.tensor([-1.0, 0.0, 5.0])).all() and (drawn <= torch.tensor([1.0, 0.5, 6.0])).all()
    assert drawn.shape == (200, 3)
    mirrored = RBFBasis(3, n_centres=10, seed=1)
    assert mirrored.n_features == 20
    torch.testing.assert_close(mirrored.centres[10:], -mirrored.centres[:10], rtol=0, atol=0)


def test_mlp_layers_and_scale():
    basis = MLPBasis(3, hidden=[5, 7, 40], activation="tanh", seed=4)
    assert basis.n_features == 40 and [w.shape for w, _ in basis.layers()] == [(5, 3), (7, 5), (40, 7)]
    # scale divides the input: a basis at scale s sees xbar as one at scale 1 sees xbar / s
    wide, unit = MLPBasis(3, scale=4.0, calibrate=False), MLPBasis(3, scale=1.0, calibrate=False)
    x = torch.randn(3, 3)
    torch.testing.assert_close(wide(x), unit(x / 4.0), rtol=0, atol=1e-14)


@pytest.mark.parametrize("make", [lambda seed: RBFBasis(3, seed=seed), lambda seed: MLPBasis(3, seed=seed)],
                         ids=["rbf", "mlp"])
def test_seeded_bases_are_reproducible(make):
    x = torch.randn(8, 3)
    first, again, other = make(7), make(7), make(8)
    torch.testing.assert_close(first(x), again(x), rtol=0, atol=0)
    torch.testing.assert_close(first.jacobian(x), again.jacobian(x), rtol=0, atol=0)
    assert not torch.allclose(first(x), other(x))
    torch.manual_seed(0)  # the global generator plays no part
    torch.testing.assert_close(make(7)(x), first(x), rtol=0, atol=0)


@pytest.mark.parametrize("make, key", [
    (lambda: RBFBasis(3, layout="hexagonal"), "layout"),
    (lambda: RBFBasis(3, n_centres=0), "n_centres"),
    (lambda: RBFBasis(3, n_centres=2.5), "n_centres"),
    (lambda: RBFBasis(3, layout="grid", counts=[3, 3]), "counts"),
    (lambda: RBFBasis(3, layout="grid", counts=0), "counts"),
    (lambda: RBFBasis(3, low=[-1.0, -1.0]), "low"),
    (lambda: RBFBasis(3, high=-2.0), "high"),
    (lambda: RBFBasis(3, width=0.0), "width"),
    (lambda: RBFBasis(3, n_centres=40, width=[1.0, 2.0]), "width"),
    (lambda: RBFBasis(3, scale=[1.0, -1.0, 1.0]), "scale"),
    (lambda: RBFBasis(3, seed="abc"), "seed"),
    (lambda: RBFBasis(3, calibrate="yes"), "calibrate"),
    (lambda: RBFBasis(8, n_centres=20), "calibrate"),  # 20 curvatures cannot reach an 8 x 8 target
    (lambda: MLPBasis(3, activation="relu6"), "activation"),
    (lambda: MLPBasis(3, hidden=[]), "hidden"),
    (lambda: MLPBasis(3, hidden=[16, 0]), "hidden"),
    (lambda: MLPBasis(3, hidden=40), "hidden"),
    (lambda: MLPBasis(3, scale=0.0), "scale"),
    (lambda: MLPBasis(3, weight_std=-1.0), "weight_std"),
    (lambda: MLPBasis(3, bias_std=float("nan")), "bias_std"),
    (lambda: MLPBasis(3, seed=1.5), "seed"),
    (lambda: MLPBasis(8, hidden=[30]), "calibrate"),
])
def test_bad_basis_arguments_name_the_key(make, key):
    with pytest.raises(ConfigError, match=f"^{key}: expected"):
        make()


def test_uncalibrated_small_bases_are_allowed():
    assert MLPBasis(8, hidden=[30], calibrate=False).n_features == 30
    assert RBFBasis(8, n_centres=20, symmetric=False, calibrate=False).n_features == 20
    assert RBFBasis(8, n_centres=20, calibrate=False).n_features == 40  # with the mirrors


# --- the critic and actor on these bases -------------------------------------------------------------------------

@pytest.mark.parametrize("basis", [
    lambda: PolynomialBasis(2, terms=["x1", "x2^2"]),
    lambda: PolynomialBasis(2, terms=[[0, 0], [2, 0]]),
    lambda: UncentredRBF(2, n_centres=4, calibrate=False),
], ids=["linear_term", "constant_term", "uncentred_gaussians"])
def test_critic_rejects_a_basis_that_does_not_vanish_at_the_goal(basis):
    with pytest.raises(ConfigError, match="^basis: expected features that vanish") as caught:
        Critic(basis(), gamma_c=1.0, c1=1.0, c2=1.0)
    assert "(features " in caught.value.got  # which ones: x1 for the linear term, 1 for the constant one


def test_the_features_that_do_not_vanish_are_named():
    with pytest.raises(ConfigError) as caught:
        check_vanishes_at_goal(PolynomialBasis(2, terms=["x1^2", "x2", "x1x2", "x1"]))
    assert caught.value.got == "max |phi(0)|, |phi'(0)| = 1 (features x2, x1)"


class UncentredRBF(RBFBasis):
    """The raw Gaussians, without the centring: what the critic must refuse."""

    def features_and_jacobian(self, xbar):
        return self.raw_features_and_jacobian(xbar)


@pytest.mark.parametrize("make, size", [(RBFBasis, 80), (MLPBasis, 64)], ids=["rbf", "mlp"])
def test_initial_weight_list_must_match_the_basis(make, size):
    basis = make(3)
    assert basis.n_features == size
    critic = Critic(basis, gamma_c=1.0, c1=1.0, c2=1.0, initial_weights=5.0)
    assert critic.initial_state(2)[0].shape == (2, size) and critic.initial_state(2)[1].shape == (2, size, size)
    assert Critic(basis, gamma_c=1.0, c1=1.0, c2=1.0, initial_weights=[1.0] * size).initial_weights.shape == (size,)
    with pytest.raises(ConfigError, match=rf"^initial_weights: expected .*{size} weights"):
        Critic(basis, gamma_c=1.0, c1=1.0, c2=1.0, initial_weights=[5.0] * 6)
    with pytest.raises(ConfigError, match="^initial_weights: expected"):
        Actor(basis, torch.eye(2), gamma_a=0.01, gamma_a2=1.0, initial_weights=[10.0] * 36)


# --- the config group ---------------------------------------------------------------------------------------------

def composed(*overrides):
    return compose(*overrides)


@pytest.mark.parametrize("experiment, n", [("wmr_paper", 3), ("ibvs_paper", 8)])
@pytest.mark.parametrize("choice, cls", [("rbf", RBFBasis), ("mlp", MLPBasis)], ids=["rbf", "mlp"])
def test_basis_group_swaps_the_features_of_a_paper_experiment(experiment, n, choice, cls):
    """basis=<b> after an experiment: no polynomial key of the experiment leaks into the new basis."""
    system = build(composed(f"experiment={experiment}", f"basis={choice}")).system
    size = {"rbf": 80, "mlp": 64}[choice]
    assert isinstance(system.basis, cls) and system.basis.n_inputs == n and system.basis.n_features == size
    assert system.critic.initial_weights.shape == (size,) and system.actor.initial_weights.shape == (size,)
    torch.testing.assert_close(system.critic.initial_weights, system.critic.initial_weights[:1].expand(size))


def test_paper_experiments_keep_their_polynomial_bases():
    wmr = build(composed()).system.basis
    assert wmr.feature_names() == PAPER_WMR_TERMS
    assert build(composed("experiment=ibvs_paper")).system.basis.n_features == 36
    # the plain polynomial option is the full quadratic basis: the paper's six WMR terms in another order
    assert sorted(build(composed("basis=polynomial")).system.basis.feature_names()) == sorted(PAPER_WMR_TERMS)


@pytest.mark.parametrize("overrides, key", [
    (["basis=rbf", "basis.width=-1"], "basis.width"),
    (["basis=rbf", "basis.layout=grid", "basis.counts=[3,3]"], "basis.counts"),
    (["experiment=ibvs_paper", "basis=mlp", "basis.hidden=[20]"], "basis.calibrate"),
    (["basis=mlp", "basis.activation=relu6"], "basis.activation"),
    (["basis=rbf", "+basis.degrees=[2]"], "basis"),  # a polynomial key on another basis
    (["basis=rbf", "critic.initial_weights=[1,2,3]"], "critic.initial_weights"),
])
def test_bad_basis_config_names_the_key(overrides, key):
    with pytest.raises(ConfigError, match=f"^{key}: expected"):
        build(composed(*overrides))


# --- the paper experiments on the new bases, through the CLI ------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("choice", ["rbf", "mlp"])
def test_wmr_paper_run_on_another_basis(aac_run, choice):
    run = aac_run("experiment=wmr_paper", f"basis={choice}", "output.figures=false", "output.tensorboard=false")
    assert run.returncode == 0, run.stderr
    metrics = run.metrics()
    assert metrics["status"] == "ok" and metrics["t_final"] == pytest.approx(20.0)
    assert metrics["final_state_error"][0] <= 0.05  # from 2.9; the polynomial basis ends near 0.007
    a_hat, b_hat = metrics["theta_hat"][0]
    assert abs(a_hat - 1.5) <= 0.01 * 1.5 and abs(b_hat - 1.0) <= 0.01


@pytest.mark.slow
@pytest.mark.parametrize("choice", ["rbf", "mlp"])
def test_ibvs_paper_run_on_another_basis(aac_run, choice):
    run = aac_run("experiment=ibvs_paper", f"basis={choice}", "output.figures=false", "output.tensorboard=false")
    assert run.returncode == 0, run.stderr
    metrics = run.metrics()
    assert metrics["status"] == "ok" and metrics["t_final"] == pytest.approx(30.0)
    assert metrics["error_ratio"][0] <= 0.05 and metrics["left_image"] == [False]
    assert abs(metrics["theta_hat"][0][0] - 0.5) <= 0.02 * 0.5


class _Squares(Basis):
    """phi = xbar^2 per input, with a Jacobian written by hand: right, or with a wrong factor, or in float32."""

    def __init__(self, n_inputs: int, factor: float = 2.0, dtype: torch.dtype | None = None):
        super().__init__()
        self.n_inputs = self.n_features = n_inputs
        self.factor, self.dtype = factor, dtype

    def forward(self, xbar):
        return (xbar ** 2).to(self.dtype or xbar.dtype)

    def jacobian(self, xbar):
        return torch.diag_embed(self.factor * xbar).to(self.dtype or xbar.dtype)


ERRORS = torch.tensor([[0.1, -0.2], [0.3, 0.05]], dtype=torch.float64)


@pytest.mark.parametrize("inference", [False, True], ids=["as build checks", "as simulate checks"])
def test_a_jacobian_written_wrong_is_refused_in_inference_mode_too(inference):
    """simulate checks a basis under torch.inference_mode(): the autograd comparison was skipped there, and a loop
    built by hand ran on 3 xbar for the derivative of xbar^2 (aac.build refused it)."""
    with torch.inference_mode(inference):
        _Squares(2).check_contract(2, ERRORS)
        with pytest.raises(ConfigError, match=r"^jacobian: expected phi'\(xbar\), the derivative of forward"):
            _Squares(2, factor=3.0).check_contract(2, ERRORS)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_a_basis_in_another_dtype_than_the_run_is_refused_on_its_method(dtype):
    xbar = ERRORS.to(torch.float64 if dtype == torch.float32 else torch.float32)
    with pytest.raises(ConfigError) as error:
        _Squares(2, dtype=dtype).check_contract(2, xbar)
    run_dtype, wrong = str(xbar.dtype).removeprefix("torch."), str(dtype).removeprefix("torch.")
    assert str(error.value) == (f"forward: expected phi(xbar) of shape (B, N) in {run_dtype} (the run's dtype), "
                                f"got '{wrong}'")


@pytest.mark.parametrize("terms, expected", [([], "at least one monomial"),
                                             (["x1^65"], "monomials of degree at most 64"),
                                             (["x1^40x1^30"], "monomials of degree at most 64")])
def test_terms_given_empty_or_beyond_the_degree_cap_are_refused(terms, expected):
    """An empty list fell back on degrees [2]; a string term escaped the cap that a row of exponents has."""
    with pytest.raises(ConfigError, match=f"^terms: expected {expected}"):
        PolynomialBasis(1, terms=terms)


@pytest.mark.parametrize("layout", ["random", "grid"])
@pytest.mark.parametrize("key, value", [("counts", "abc"), ("counts", [3, 3]), ("counts", 0), ("n_centres", 0),
                                        ("n_centres", 2.5)])
def test_an_rbf_basis_checks_both_layouts_sizes_whichever_it_uses(layout, key, value):
    """A wrong ``counts`` under the random layout (or ``n_centres`` under the grid) had passed unseen."""
    with pytest.raises(ConfigError, match=f"^{key}: expected"):
        RBFBasis(n_inputs=3, layout=layout, **{key: value})
