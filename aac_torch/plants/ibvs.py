"""Image-based visual servoing (the paper's section V.A): N image points seen by a moving camera.

The state is the normalized image coordinates of N points, x = (x1_1, x2_1, x1_2, x2_2, ...) in R^2N; the input is
u = (v, w) in R^6; theta is the inverse depth. The paper's image Jacobian of one point is

    g_i = [[theta, 0, -x1 theta, -x1 x2, 1 + x1^2, -x2],
           [0, theta, -x2 theta, -1 - x2^2, x1 x2, x1]],

so the translational columns (the first three) are linear in theta and form the regressor Y(x), and the rotational
columns, free of theta, form the offset y0(x).

Sign convention: this g is MINUS the classic interaction matrix L of Chaumette & Hutchinson (2006), xdot = L v_c for
the camera twist v_c. So the paper's u is minus the camera twist, and under u = (v, w) a point fixed in the world
moves in the camera frame as Pdot = v + w x P.
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch

from aac_torch.errors import ConfigError, check_count
from aac_torch.module_parts import Part
from aac_torch.per_run import PerRunSettings, run_rows
from aac_torch.plants.base import DriftFreePlant

MAX_POINTS = 10_000  # image points; the state has two numbers per point and the regressor a column per point

DEPTH_MODELS = ("constant", "rigid")


class ImageBasedVisualServo(DriftFreePlant, PerRunSettings):
    """IBVS of N points with unknown inverse depth.

    The depth models: ``"constant"``: xdot = g(x, theta_true) u with theta fixed; no hidden state. ``"rigid"``: the
    truth a camera sees. The N points are rigidly fixed in the world; in the camera frame P_i = Z_i (x1_i, x2_i, 1)
    moves as Pdot = v + w x P. The depths Z_i are the hidden state (hidden_dim = N) and the features move by the
    projection, xdot_i = (Pdot_xy - x_i Pdot_z) / Z_i.

    The true parameters reported for logging (:meth:`true_parameters`) are, with a scalar theta, the MEAN of the N
    true inverse depths 1/Z_i at that instant, and with per-point theta the N inverse depths themselves. The configured
    depths may hold one set per run (:class:`~aac_torch.per_run.PerRunSettings`: a batch of sweep jobs over
    ``plant.inverse_depth``, each run with its own true theta).

    Parameters
    ----------
    n_points : int
        N, the number of image points (n = 2N states, m = 6 inputs).
    inverse_depth : float | Sequence[float]
        The true inverse depth 1/Z at t = 0, in 1/m: one number for every point, or a list of N (one per point;
        with a scalar theta and the constant model all N must be equal).
    depth_model : str
        How the simulated truth moves the features: ``constant`` (the paper's model: one inverse depth held fixed)
        or ``rigid`` (points fixed in the world, their depths moving with the camera, while the controller still
        estimates one theta).
    per_point_depth : bool
        Whether theta holds one inverse depth per point (theta in R^N, p = N; point i's translational columns use
        theta_i). False: theta is one scalar shared by all points (p = 1, the paper).
    """

    per_run_settings = ("initial_inverse_depth",)
    _translation_map, _rotation_map = Part(), Part()  # read at every evaluation (aac_torch/module_parts.py)
    input_names = ("v_x", "v_y", "v_z", "w_x", "w_y", "w_z")
    input_units = ("m/s",) * 3 + ("rad/s",) * 3

    def __init__(self, n_points: int = 4, inverse_depth: float | Sequence[float] = 0.5,
                 depth_model: str = "constant", per_point_depth: bool = False):
        n_points = check_count("n_points", n_points, maximum=MAX_POINTS)
        if depth_model not in DEPTH_MODELS:
            raise ConfigError("depth_model", f"one of {list(DEPTH_MODELS)}", depth_model)
        if not isinstance(per_point_depth, bool):
            raise ConfigError("per_point_depth", "true or false", per_point_depth)
        try:
            depths = torch.as_tensor(inverse_depth, dtype=torch.get_default_dtype())
        except (TypeError, ValueError):
            raise ConfigError("inverse_depth", f"a positive number or a list of {n_points}",
                              inverse_depth) from None
        if depths.ndim == 0:
            depths = depths.expand(n_points).clone()
        if depths.shape != (n_points,):
            raise ConfigError("inverse_depth", f"a positive number or a list of {n_points}", inverse_depth)
        if not (torch.isfinite(depths).all() and (depths > 0).all()):
            raise ConfigError("inverse_depth", "positive finite inverse depths 1/Z (points in front of the "
                              "camera)", inverse_depth)
        if depth_model == "constant" and not per_point_depth and not torch.all(depths == depths[0]):
            raise ConfigError("inverse_depth", "one inverse depth for the constant-depth model with a scalar "
                              "theta (or per_point_depth: true)", inverse_depth)
        super().__init__(n=2 * n_points, m=6, p=n_points if per_point_depth else 1)
        self.n_points = n_points
        self.depth_model = depth_model
        self.per_point_depth = per_point_depth
        self.hidden_dim = n_points if depth_model == "rigid" else 0
        self.register_buffer("initial_inverse_depth", depths)
        # the nominal theta: the model's constant (constant), or the truth at t = 0 (rigid)
        self.set_theta_true(depths if per_point_depth else depths.mean().reshape(1))
        # x_{1,i}, x_{2,i}: point i's normalized image coordinates (no unit)
        self.state_names = tuple(f"x_{{{k},{i + 1}}}" for i in range(n_points) for k in (1, 2))
        self.param_names = tuple(rf"\theta_{{{i + 1}}}" for i in range(n_points)) if per_point_depth else (r"\theta",)
        self.param_units = ("1/m",) * self.p  # inverse depths
        # Y(x) and y0(x), the blocks below, as constant maps of each point's monomials (_monomial_map): a product
        # each instead of the blocks' two dozen small operations, three times per evaluation of the laws
        self.register_buffer("_translation_map", self._monomial_map(self._translation_blocks, 0), persistent=False)
        self.register_buffer("_rotation_map", self._monomial_map(self._rotation_blocks, 3), persistent=False)

    # --- the paper's model ---------------------------------------------------------------------------------------
    def _points(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(x1, x2), each (B, N)."""
        points = x.reshape(x.shape[0], self.n_points, 2)
        return points[..., 0], points[..., 1]

    def _translation_blocks(self, x: torch.Tensor) -> torch.Tensor:
        """The translational block of each point per unit inverse depth: (B, N, 2, 3) = [[1, 0, -x1], [0, 1, -x2]]."""
        x1, x2 = self._points(x)
        one, zero = torch.ones_like(x1), torch.zeros_like(x1)
        return torch.stack([torch.stack([one, zero, -x1], -1), torch.stack([zero, one, -x2], -1)], -2)

    def _rotation_blocks(self, x: torch.Tensor) -> torch.Tensor:
        """The rotational block of each point: (B, N, 2, 3) = [[-x1 x2, 1 + x1^2, -x2], [-1 - x2^2, x1 x2, x1]]."""
        x1, x2 = self._points(x)
        return torch.stack([torch.stack([-x1 * x2, 1 + x1 * x1, -x2], -1),
                            torch.stack([-1 - x2 * x2, x1 * x2, x1], -1)], -2)

    def _monomial_map(self, blocks: Callable[[torch.Tensor], torch.Tensor], column: int) -> torch.Tensor:
        """(7, 12): the constant, then the coefficients of x1, x2, x1^2, x1 x2, x2 x1, x2^2 (x2 x1's zero) in one
        point's 2 x 6 block of g (row-major) whose columns ``column`` to ``column + 2`` are ``blocks`` (of degree 2
        or less), the others zero; read off ``blocks`` at points with coordinates 0 and +-1, exactly."""
        def at(x1: float, x2: float) -> torch.Tensor:
            points = torch.tensor([[x1, x2] * self.n_points], dtype=self.initial_inverse_depth.dtype)
            row = torch.zeros(2, 6, dtype=points.dtype)
            row[:, column:column + 3] = blocks(points)[0, 0]
            return row.reshape(12)

        constant, right, left, up, down = at(0, 0), at(1, 0), at(-1, 0), at(0, 1), at(0, -1)
        x1, x2 = (right - left) / 2, (up - down) / 2
        x1x1, x2x2 = (right + left) / 2 - constant, (up + down) / 2 - constant
        x1x2 = at(1, 1) - constant - x1 - x2 - x1x1 - x2x2
        return torch.stack([constant, x1, x2, x1x1, x1x2, torch.zeros_like(x1x2), x2x2])

    def _mapped(self, mapping: torch.Tensor, points: torch.Tensor, quadratic: torch.Tensor | None) -> torch.Tensor:
        """vec of the blocks of ``mapping`` (:meth:`_monomial_map`) at the points (B N, 2) with their products
        (B N, 4) (None: a map of degree 1): (B, 12N)."""
        monomials, rows = (points, mapping[1:3]) if quadratic is None else (torch.cat([points, quadratic], 1),
                                                                          mapping[1:])
        return self._vec(torch.addmm(mapping[0], monomials, rows).view(-1, self.n_points, 2, 6))

    @staticmethod
    def _vec(blocks: torch.Tensor) -> torch.Tensor:
        """Per-point blocks (B, N, 2, m, ...) -> column-major vec (B, n*m, ...)."""
        b, points, _, m = blocks.shape[:4]
        stacked = blocks.reshape(b, 2 * points, m, *blocks.shape[4:])  # g (B, n, m, ...)
        return stacked.transpose(1, 2).reshape(b, m * 2 * points, *blocks.shape[4:])

    def regressor(self, x: torch.Tensor) -> torch.Tensor:
        """Y(x): (B, 12N, p), the translational columns per unit inverse depth (point i's on theta_i if per point)."""
        if self.per_point_depth:
            translation = self._translation_blocks(x)
            blocks = torch.cat([translation, torch.zeros_like(translation)], dim=-1)  # (B, N, 2, 6)
            eye = torch.eye(self.n_points, dtype=x.dtype, device=x.device)
            return self._vec(blocks[..., None] * eye[None, :, None, None, :])
        return self._mapped(self._translation_map, x.reshape(-1, 2), None)[..., None]

    def regressor_offset(self, x: torch.Tensor) -> torch.Tensor:
        """y0(x): (B, 12N), the rotational columns, free of theta."""
        points = x.reshape(-1, 2)
        products = (points.unsqueeze(2) * points.unsqueeze(1)).view(-1, 4)  # x1^2, x1 x2, x2 x1, x2^2
        return self._mapped(self._rotation_map, points, products)

    def interaction(self, x: torch.Tensor, inverse_depths: torch.Tensor) -> torch.Tensor:
        """The paper's g with each point's own inverse depth: (B, 2N, 6) from inverse_depths (B, N) or (B, 1).

        With the true depths this is the exact image Jacobian, minus the classic interaction matrix.
        """
        translation = self._translation_blocks(x) * inverse_depths.expand(x.shape[0], self.n_points)[..., None, None]
        blocks = torch.cat([translation, self._rotation_blocks(x)], dim=-1)
        return blocks.reshape(x.shape[0], self.n, self.m)

    # --- the truth ---------------------------------------------------------------------------------------------
    def true_inverse_depths(self, x: torch.Tensor, hidden: torch.Tensor | None) -> torch.Tensor:
        """Each point's true inverse depth 1/Z_i at this instant: (B, N)."""
        if self.depth_model == "rigid":
            return 1.0 / hidden
        return self.theta_rows(x.shape[0]).expand(x.shape[0], self.n_points)

    def initial_inverse_depths(self, rows: int) -> torch.Tensor:
        """The true 1/Z_i at t = 0, (rows, N): the configured ones, or those of per-run true parameters (a scalar
        theta scales the configured depths of all points by theta / their mean). Per-run configured depths (a batch of
        sweep jobs, each run's theta its own depths') are each run's."""
        if self.initial_inverse_depth.ndim == 2:
            return run_rows(self.initial_inverse_depth, rows)
        nominal = self.initial_inverse_depth.expand(rows, self.n_points)
        if self.theta_true.ndim == 1:
            return nominal
        theta = self.theta_rows(rows)
        return theta if self.per_point_depth else nominal * theta / self.initial_inverse_depth.mean()

    def _point_velocities(self, x: torch.Tensor, u: torch.Tensor,
                          depths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """P_i = Z_i (x1, x2, 1) and Pdot_i = v + w x P_i in the camera frame: each (B, N, 3)."""
        x1, x2 = self._points(x)
        points = depths[..., None] * torch.stack([x1, x2, torch.ones_like(x1)], -1)
        v, w = u[:, None, :3], u[:, None, 3:].expand_as(points)
        return points, v + torch.linalg.cross(w, points, dim=-1)

    def true_derivative(self, t: torch.Tensor, x: torch.Tensor, u: torch.Tensor, hidden: torch.Tensor | None = None,
                        regressor: torch.Tensor | None = None, offset: torch.Tensor | None = None) -> torch.Tensor:
        """constant: g(x, theta_true) u. rigid: xdot_i = (Pdot_xy - x_i Pdot_z) / Z_i of the moving points."""
        if self.depth_model == "constant":
            return super().true_derivative(t, x, u, hidden, regressor, offset)
        points, rates = self._point_velocities(x, u, hidden)
        features = points[..., :2] / points[..., 2:]
        return ((rates[..., :2] - features * rates[..., 2:]) / points[..., 2:]).reshape(x.shape[0], self.n)

    def initial_hidden(self, x0: torch.Tensor) -> torch.Tensor:
        """rigid: the depths Z_i = 1 / inverse_depth_i at t = 0, (B, N); constant: (B, 0)."""
        if self.depth_model == "rigid":
            return (1.0 / self.initial_inverse_depths(x0.shape[0])).to(x0).clone()
        return x0.new_zeros(x0.shape[0], 0)

    def hidden_derivative(self, t: torch.Tensor, x: torch.Tensor, u: torch.Tensor,
                          hidden: torch.Tensor) -> torch.Tensor:
        """rigid: Zdot_i = (v + w x P_i)_z."""
        if self.depth_model == "constant":
            return torch.zeros_like(hidden)
        return self._point_velocities(x, u, hidden)[1][..., 2]

    def true_parameters(self, x: torch.Tensor, hidden: torch.Tensor) -> torch.Tensor:
        """(B, p): per-point theta: the N true inverse depths; scalar theta: their mean (rigid), theta_true (constant)."""
        inverse = self.true_inverse_depths(x, hidden)
        return inverse if self.per_point_depth else inverse.mean(dim=-1, keepdim=True)

    def extra_signals(self, x: torch.Tensor, hidden: torch.Tensor) -> dict[str, torch.Tensor]:
        """{"true_inverse_depth": (B, N)}: each point's true 1/Z_i."""
        return {"true_inverse_depth": self.true_inverse_depths(x, hidden)}

    def extra_repr(self) -> str:
        return (f"n_points={self.n_points}, depth_model={self.depth_model}, per_point_depth={self.per_point_depth}, "
                f"inverse_depth={self.initial_inverse_depth.tolist()}")
