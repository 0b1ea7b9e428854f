"""The IBVS plant, the camera model and the classic IBVS baseline.

Tolerances: identities that hold exactly in exact arithmetic are checked to 1e-12 (float64 round-off on O(1) values);
finite differences to the stated bound of their truncation error.
"""

from __future__ import annotations

import pytest
import torch

from aac_torch.baselines import ClassicIBVS
from aac_torch.errors import ConfigError
from aac_torch.plants import ImageBasedVisualServo, PinholeCamera

# float64: tests/conftest.py sets the default dtype around every test

EXACT = dict(rtol=0, atol=1e-12)


@pytest.fixture
def generator() -> torch.Generator:
    return torch.Generator().manual_seed(1234)


def random_features(generator: torch.Generator, batch: int = 5, points: int = 4) -> torch.Tensor:
    return 0.6 * (2 * torch.rand(batch, 2 * points, generator=generator) - 1)


def classic_interaction(x: torch.Tensor, depths: torch.Tensor) -> torch.Tensor:
    """The interaction matrix L of Chaumette & Hutchinson (2006), eq. (11), for xdot = L v_c: (B, 2N, 6).

    Written out here on its own, row by row, from x = (x_1, y_1, x_2, y_2, ...) and depths Z (B, N).
    """
    batch, points = depths.shape
    rows = []
    for i in range(points):
        xi, yi, z = x[:, 2 * i], x[:, 2 * i + 1], depths[:, i]
        zero = torch.zeros_like(xi)
        rows.append(torch.stack([-1 / z, zero, xi / z, xi * yi, -(1 + xi**2), yi], dim=-1))
        rows.append(torch.stack([zero, -1 / z, yi / z, 1 + yi**2, -xi * yi, -xi], dim=-1))
    return torch.stack(rows, dim=1)


def rigid_flow(points: torch.Tensor, u: torch.Tensor, dt: float) -> torch.Tensor:
    """Points (B, N, 3) after dt under Pdot = v + w x P with constant u = (v, w): the exact flow, via the matrix
    exponential of the affine generator [[ [w]_x, v ], [0, 0]]."""
    batch = u.shape[0]
    v, w = u[:, :3], u[:, 3:]
    generator = torch.zeros(batch, 4, 4)
    generator[:, 0, 1], generator[:, 0, 2] = -w[:, 2], w[:, 1]
    generator[:, 1, 0], generator[:, 1, 2] = w[:, 2], -w[:, 0]
    generator[:, 2, 0], generator[:, 2, 1] = -w[:, 1], w[:, 0]
    generator[:, :3, 3] = v
    flow = torch.linalg.matrix_exp(dt * generator)
    homogeneous = torch.cat([points, torch.ones_like(points[..., :1])], dim=-1)
    return torch.einsum("bij,bnj->bni", flow, homogeneous)[..., :3]


def project(points: torch.Tensor) -> torch.Tensor:
    """(B, N, 3) camera-frame points -> the IBVS state (B, 2N)."""
    return (points[..., :2] / points[..., 2:]).flatten(1)


# --- (a) the linear-in-parameters form ------------------------------------------------------------------------------
@pytest.mark.parametrize("per_point", [False, True])
def test_kronecker_identity(generator, per_point):
    plant = ImageBasedVisualServo(n_points=4, inverse_depth=0.5, per_point_depth=per_point)
    x = random_features(generator)
    u = torch.randn(x.shape[0], 6, generator=generator)
    theta = 0.1 + torch.rand(x.shape[0], plant.p, generator=generator)
    assert plant.regressor(x).shape == (5, 8 * 6, plant.p)
    assert plant.regressor_offset(x).shape == (5, 8 * 6)
    g = plant.gain(x, theta)
    gu = torch.einsum("bnm,bm->bn", g, u)
    # (u^T kron I_n) (Y theta) + (u^T kron I_n) y0, with an explicit Kronecker product
    for b in range(x.shape[0]):
        kron = torch.kron(u[b][None, :], torch.eye(plant.n))  # (n, n m)
        y_theta = plant.regressor(x[b:b + 1])[0] @ theta[b]
        y0 = plant.regressor_offset(x[b:b + 1])[0]
        torch.testing.assert_close(kron @ y_theta + kron @ y0, gu[b], **EXACT)
        # vec is column-major: vec(g) stacks the columns of g
        torch.testing.assert_close(y_theta + y0, g[b].T.reshape(-1), **EXACT)
    calY, drift = plant.lip_regressor(x, u)
    assert calY.shape == (5, 8, plant.p)
    torch.testing.assert_close(torch.einsum("bnp,bp->bn", calY, theta) + drift, gu, **EXACT)


def test_gain_is_the_papers_jacobian(generator):
    plant = ImageBasedVisualServo(n_points=4)
    x = random_features(generator)
    theta = torch.full((x.shape[0], 1), 0.7)
    g = plant.gain(x, theta)
    for i in range(4):
        x1, x2 = x[:, 2 * i], x[:, 2 * i + 1]
        t = theta[:, 0]
        paper = torch.stack([torch.stack([t, 0 * t, -x1 * t, -x1 * x2, 1 + x1**2, -x2], -1),
                             torch.stack([0 * t, t, -x2 * t, -1 - x2**2, x1 * x2, x1], -1)], 1)
        torch.testing.assert_close(g[:, 2 * i:2 * i + 2], paper, **EXACT)



@pytest.mark.parametrize("points", [1, 4, 7])
def test_regressor_and_offset_maps_equal_the_blocks(generator, points):
    """Y(x) and y0(x), evaluated as constant maps of each point's monomials, are the paper's blocks bit for bit."""
    plant = ImageBasedVisualServo(n_points=points)
    x = torch.cat([random_features(generator, points=points), 1e3 * random_features(generator, points=points)])
    translation, rotation = plant._translation_blocks(x), plant._rotation_blocks(x)
    zeros = torch.zeros_like(translation)
    assert torch.equal(plant.regressor(x), plant._vec(torch.cat([translation, zeros], dim=-1))[..., None])
    assert torch.equal(plant.regressor_offset(x), plant._vec(torch.cat([zeros, rotation], dim=-1)))

# --- (b) the sign convention ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("per_point", [False, True])
def test_gain_is_minus_classic_interaction_matrix(generator, per_point):
    plant = ImageBasedVisualServo(n_points=4, per_point_depth=per_point)
    x = random_features(generator)
    if per_point:
        depths = 0.5 + 3 * torch.rand(x.shape[0], 4, generator=generator)
        theta = 1 / depths
    else:
        theta = 0.2 + torch.rand(x.shape[0], 1, generator=generator)
        depths = (1 / theta).expand(-1, 4)
    torch.testing.assert_close(plant.gain(x, theta), -classic_interaction(x, depths), **EXACT)
    torch.testing.assert_close(plant.interaction(x, 1 / depths), -classic_interaction(x, depths), **EXACT)


# --- (c) the image Jacobian against the projection of rigidly moving points -----------------------------------------
def test_jacobian_matches_finite_difference_of_projection(generator):
    batch, points, h = 6, 4, 1e-5
    x = random_features(generator, batch, points)
    depths = 0.5 + 3 * torch.rand(batch, points, generator=generator)
    u = torch.randn(batch, 6, generator=generator)
    world = depths[..., None] * torch.cat([x.reshape(batch, points, 2), torch.ones(batch, points, 1)], -1)
    fd = (project(rigid_flow(world, u, h)) - project(rigid_flow(world, u, -h))) / (2 * h)
    depth_fd = (rigid_flow(world, u, h)[..., 2] - rigid_flow(world, u, -h)[..., 2]) / (2 * h)
    # central difference: truncation ~ h^2 |x'''| / 6 ~ 1e-10 * O(10) for these magnitudes; round-off ~ 1e-16 / h
    tolerance = dict(rtol=0, atol=1e-8)

    per_point = ImageBasedVisualServo(n_points=points, per_point_depth=True)
    torch.testing.assert_close(torch.einsum("bnm,bm->bn", per_point.gain(x, 1 / depths), u), fd, **tolerance)

    rigid = ImageBasedVisualServo(n_points=points, depth_model="rigid")
    torch.testing.assert_close(rigid.true_derivative(torch.tensor(0.0), x, u, depths), fd, **tolerance)
    torch.testing.assert_close(rigid.hidden_derivative(torch.tensor(0.0), x, u, depths), depth_fd, **tolerance)

    # one common depth: the paper's scalar-theta g is the same Jacobian
    common = depths[:, :1].expand(-1, points)
    world = common[..., None] * torch.cat([x.reshape(batch, points, 2), torch.ones(batch, points, 1)], -1)
    fd = (project(rigid_flow(world, u, h)) - project(rigid_flow(world, u, -h))) / (2 * h)
    scalar = ImageBasedVisualServo(n_points=points)
    torch.testing.assert_close(torch.einsum("bnm,bm->bn", scalar.gain(x, 1 / depths[:, :1]), u), fd, **tolerance)


# --- (d) the two depth models agree where the depth is common -------------------------------------------------------
@pytest.mark.parametrize("per_point", [False, True])
def test_constant_and_rigid_agree_at_common_depth(generator, per_point):
    constant = ImageBasedVisualServo(n_points=4, inverse_depth=0.7, per_point_depth=per_point)
    rigid = ImageBasedVisualServo(n_points=4, inverse_depth=0.7, depth_model="rigid", per_point_depth=per_point)
    x = random_features(generator)
    u = torch.randn(x.shape[0], 6, generator=generator)
    t = torch.tensor(0.0)
    hidden = rigid.initial_hidden(x)
    assert constant.hidden_dim == 0 and constant.initial_hidden(x).shape == (5, 0)
    assert rigid.hidden_dim == 4 and hidden.shape == (5, 4)
    torch.testing.assert_close(hidden, torch.full((5, 4), 1 / 0.7), **EXACT)
    torch.testing.assert_close(rigid.true_derivative(t, x, u, hidden),
                               constant.true_derivative(t, x, u, constant.initial_hidden(x)), **EXACT)
    torch.testing.assert_close(rigid.true_parameters(x, hidden), constant.true_parameters(x, None), **EXACT)
    for plant, h in [(constant, constant.initial_hidden(x)), (rigid, hidden)]:
        signal = plant.extra_signals(x, h)["true_inverse_depth"]
        torch.testing.assert_close(signal, torch.full((5, 4), 0.7), **EXACT)


def test_rigid_true_parameters_and_per_point_initial_depths(generator):
    inverse = [0.4, 0.5, 0.6, 0.8]
    x = random_features(generator)
    scalar = ImageBasedVisualServo(inverse_depth=inverse, depth_model="rigid")
    per_point = ImageBasedVisualServo(inverse_depth=inverse, depth_model="rigid", per_point_depth=True)
    hidden = scalar.initial_hidden(x)
    torch.testing.assert_close(hidden, (1 / torch.tensor(inverse)).expand(5, 4), **EXACT)
    torch.testing.assert_close(scalar.true_parameters(x, hidden), torch.full((5, 1), sum(inverse) / 4), **EXACT)
    torch.testing.assert_close(per_point.true_parameters(x, hidden), torch.tensor(inverse).expand(5, 4), **EXACT)
    assert scalar.p == 1 and per_point.p == 4
    assert len(scalar.state_names) == 8 and len(per_point.param_names) == 4
    assert scalar.input_names == ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")


# --- (e) the camera -------------------------------------------------------------------------------------------------
def test_camera_round_trip_and_inside_image(generator):
    camera = PinholeCamera()
    pixels = torch.tensor([[50.0, 50.0], [100.0, 50.0], [100.0, 100.0], [50.0, 100.0]])
    features = camera.features_from_pixels(pixels)
    assert features.shape == (8,)
    torch.testing.assert_close(features[:2], torch.tensor([-0.5625, -0.5625]), **EXACT)  # (50 - 500) / 800
    torch.testing.assert_close(camera.pixels_from_features(features[None])[0], pixels, **EXACT)
    random_pixels = 1000 * torch.rand(3, 7, 2, generator=generator)
    torch.testing.assert_close(camera.to_pixels(camera.to_normalized(random_pixels)), random_pixels, rtol=0,
                               atol=1e-10)
    flat = random_pixels.flatten(1)  # (3, 14): the same maps on flat (u, v) vectors
    torch.testing.assert_close(camera.to_normalized(flat), camera.to_normalized(random_pixels).flatten(1), **EXACT)
    anisotropic = PinholeCamera(focal_length=(800.0, 600.0), principal_point=(320.0, 240.0), image_size=(640, 480))
    torch.testing.assert_close(anisotropic.to_normalized(torch.tensor([920.0, 840.0])), torch.tensor([0.75, 1.0]),
                               **EXACT)

    inside = camera.inside_image(torch.tensor([[500.0, 500.0], [0.0, 1000.0], [-0.1, 500.0], [500.0, 1000.1],
                                               [1200.0, -5.0]]))
    assert inside.tolist() == [True, True, False, False, False]
    assert camera.features_inside_image(features[None]).shape == (1, 4)
    assert camera.features_inside_image(features[None]).all()
    assert not camera.features_inside_image(torch.tensor([[0.7, 0.0]])).any()  # 0.7 * 800 + 500 = 1060 > 1000


# --- (f) the classic IBVS law ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("depth_model", ["constant", "rigid"])
def test_classic_ibvs_true_depth_gives_projected_exponential_decrease(generator, depth_model):
    plant = ImageBasedVisualServo(n_points=4, inverse_depth=0.5, depth_model=depth_model)
    x = random_features(generator)
    xbar = 0.2 * torch.randn(x.shape[0], 8, generator=generator)
    if depth_model == "rigid":
        hidden = 0.5 + 3 * torch.rand(x.shape[0], 4, generator=generator)  # points at different depths
        depths = hidden
    else:
        hidden = plant.initial_hidden(x)
        depths = torch.full((x.shape[0], 4), 2.0)
    law = ClassicIBVS(gain=0.8, depth="true")
    t = torch.tensor(0.0)
    u = law(t, x, xbar, hidden, plant)
    xdot = plant.true_derivative(t, x, u, hidden)
    g = -classic_interaction(x, depths)
    projector = g @ torch.linalg.pinv(g)
    torch.testing.assert_close(xdot, -0.8 * torch.einsum("bij,bj->bi", projector, xbar), rtol=0, atol=1e-10)
    # a feature error in the range of g decays exactly as xbar_dot = -lambda xbar
    in_range = torch.einsum("bij,bj->bi", g, torch.randn(x.shape[0], 6, generator=generator))
    xdot = plant.true_derivative(t, x, law(t, x, in_range, hidden, plant), hidden)
    torch.testing.assert_close(xdot, -0.8 * in_range, rtol=0, atol=1e-10)


def test_classic_ibvs_desired_and_fixed_use_the_given_inverse_depth(generator):
    plant = ImageBasedVisualServo(n_points=4, inverse_depth=0.5, depth_model="rigid")
    x = random_features(generator)
    xbar = 0.1 * torch.randn(x.shape[0], 8, generator=generator)
    hidden = 0.5 + 3 * torch.rand(x.shape[0], 4, generator=generator)
    g = -classic_interaction(x, torch.full((x.shape[0], 4), 1 / 0.3))
    expected = -0.5 * torch.einsum("bmn,bn->bm", torch.linalg.pinv(g), xbar)
    for depth in ("desired", "fixed"):
        u = ClassicIBVS(depth=depth, inverse_depth=0.3)(torch.tensor(0.0), x, xbar, hidden, plant)
        torch.testing.assert_close(u, expected, rtol=0, atol=1e-10)


@pytest.mark.parametrize("given", ["true", "'true'", "desired"])
def test_classic_ibvs_takes_its_depth_as_the_command_line_writes_it(given):
    """A bare true on the command line is a boolean to Hydra, which the str field records as "True": it is the
    depth "true" (it was refused), as the quoted 'true' is."""
    import aac_torch as aac

    cfg = aac.compose("experiment=ibvs_paper", "controller=classic_ibvs", f"controller.policy.depth={given}")
    assert aac.build(cfg).system.policy.depth == given.strip("'")


# --- (g) config errors ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kwargs, key", [
    (dict(depth_model="elastic"), "depth_model"),
    (dict(inverse_depth=-0.5), "inverse_depth"),
    (dict(inverse_depth=0.0), "inverse_depth"),
    (dict(inverse_depth=float("inf")), "inverse_depth"),
    (dict(inverse_depth=[0.5, 0.5]), "inverse_depth"),
    (dict(inverse_depth=[0.5, 0.5, 0.6, 0.5]), "inverse_depth"),  # constant model, scalar theta
    (dict(inverse_depth="deep"), "inverse_depth"),
    (dict(n_points=0), "n_points"),
    (dict(n_points=2.5), "n_points"),
    (dict(per_point_depth="yes"), "per_point_depth"),
])
def test_plant_config_errors_name_the_key(kwargs, key):
    with pytest.raises(ConfigError) as error:
        ImageBasedVisualServo(**kwargs)
    assert error.value.key == key
    assert str(error.value).startswith(key)


@pytest.mark.parametrize("factory, key", [
    (lambda: ClassicIBVS(depth="estimated"), "depth"),
    (lambda: ClassicIBVS(gain=0.0), "gain"),
    (lambda: ClassicIBVS(depth="fixed", inverse_depth=-1.0), "inverse_depth"),
    (lambda: PinholeCamera(focal_length=-800.0), "focal_length"),
    (lambda: PinholeCamera(image_size=(1000, 0)), "image_size"),
    (lambda: PinholeCamera(principal_point=(1.0, 2.0, 3.0)), "principal_point"),
])
def test_baseline_and_camera_config_errors_name_the_key(factory, key):
    with pytest.raises(ConfigError) as error:
        factory()
    assert error.value.key == key


def test_valid_per_point_lists_are_accepted():
    plant = ImageBasedVisualServo(inverse_depth=[0.5, 0.5, 0.6, 0.5], per_point_depth=True)
    torch.testing.assert_close(plant.theta_true, torch.tensor([0.5, 0.5, 0.6, 0.5]), **EXACT)
    rigid = ImageBasedVisualServo(inverse_depth=[0.5, 0.5, 0.6, 0.5], depth_model="rigid")
    torch.testing.assert_close(rigid.theta_true, torch.tensor([0.525]), **EXACT)
