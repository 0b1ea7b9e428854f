"""A plain NumPy/SciPy implementation of the AAC closed loop, written as a careful user would, to check the framework
against and to time it beside.

Same laws as README.md "The method, as implemented", same history stack (aac_torch/learning/history_stack.py), same
derivative estimate (a finite-difference stencil on dense output at the stencil times), same smooth projections
(aac_torch/learning/projection.py), same probing signal (aac_torch/probing.py), same segment-by-segment integration
between stack recordings (aac_torch/simulation.py), with ``scipy.integrate.solve_ivp(method="RK45")`` at the
framework's rtol/atol. B runs are integrated as ONE stacked state, like the framework does.

The laws are written independently of the framework's vec/Kronecker bookkeeping: each plant gives its input gain as

    g(x, theta) = G0(x) + sum_p G1(x)[..., p] theta_p        G0 (B, n, m), G1 = dg/dtheta (B, n, m, p)

so calY = G1 . u (B, n, p), the drift is G0 u, and Y^T (u^T kron Wc^T phi')^T = (phi'^T Wc)^T (dg/dtheta) u_hat.

Only the numbers come from the framework: :func:`problem_from_experiment` reads them from the objects that
``aac_torch.experiment.build(cfg)`` made from the composed Hydra config (:func:`problem_from_overrides`).

    python benchmarks/numpy_reference.py                        # the WMR paper run, framework beside it
    python benchmarks/numpy_reference.py experiment=ibvs_paper  # the IBVS paper run (constant depth)
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

_TIME_DECIMALS = 12  # as aac_torch/simulation.py: times closer than 1e-12 s are one time

# finite-difference stencils: xdot(t) ~ sum_i w_i x(t + o_i h) / h (as aac_torch/learning/derivatives.py)
STENCILS = {
    "exact": None,
    "central": ((-1.0, 0.0, 1.0), (-0.5, 0.0, 0.5)),
    "five_point": ((-2.0, -1.0, 0.0, 1.0, 2.0), (1 / 12, -8 / 12, 0.0, 8 / 12, -1 / 12)),
    "backward": ((-2.0, -1.0, 0.0), (0.5, -2.0, 1.5)),
}


# ----------------------------------------------------------------------------------------------------------------
# the problem: every number of one experiment
# ----------------------------------------------------------------------------------------------------------------
@dataclass
class Problem:
    plant: str  # "wmr" or "ibvs"
    n: int
    m: int
    p: int
    theta_true: np.ndarray  # (p,), or (B, p) per run (batch=monte_carlo)
    x_d: np.ndarray  # (n,)
    x0: np.ndarray  # (B, n)
    exponents: np.ndarray  # (N, n) monomial exponents of the basis
    Q: np.ndarray
    R: np.ndarray
    gamma_c: float
    c1: float
    c2: float
    gamma: float
    wc0: np.ndarray  # (N,)
    wc_bound: float
    gamma_a: float
    gamma_a2: float
    wa0: np.ndarray  # (N,)
    wa_bound: float
    gamma_theta: float
    k_cl: float
    sigma2: float
    theta0: np.ndarray  # (p,)
    theta_min: np.ndarray
    theta_max: np.ndarray
    band: float
    stack_size: int
    dt_stack: float
    derivative: str
    h: float
    fe_threshold: float
    probe_amplitude: float  # 0: no probing
    probe_decay: float
    error_ratio: float  # a run with ||xbar|| beyond this multiple of ||xbar(0)|| is frozen (limits.error_ratio)
    t_final: float
    dt_sample: float
    rtol: float
    atol: float
    n_points: int = 0  # IBVS
    per_point_depth: bool = False  # IBVS
    extra: dict = field(default_factory=dict)

    @property
    def N(self) -> int:
        return self.exponents.shape[0]

    @property
    def batch(self) -> int:
        return self.x0.shape[0]


def problem_from_experiment(experiment) -> Problem:
    """Every number of the framework's Experiment (``aac_torch.experiment.build(cfg)``), as NumPy arrays."""
    from aac_torch.plants import ImageBasedVisualServo, WheeledMobileRobot
    from aac_torch.probing import NoProbe, PaperProbe

    s = experiment.system
    plant, est, critic, actor, probe = s.plant, s.estimator, s.critic, s.actor, s.probe
    a = lambda t: t.detach().cpu().numpy().astype(np.float64).copy()  # noqa: E731
    if s.policy is not None:
        raise NotImplementedError("the NumPy reference implements the actor-critic controller only")
    if isinstance(plant, WheeledMobileRobot):
        kind, extra = "wmr", {}
    elif isinstance(plant, ImageBasedVisualServo):
        if plant.depth_model != "constant":
            raise NotImplementedError("the NumPy reference implements the constant-depth IBVS model only")
        kind, extra = "ibvs", {"n_points": plant.n_points, "per_point_depth": plant.per_point_depth}
    else:
        raise NotImplementedError(f"no NumPy plant for {type(plant).__name__}")
    if isinstance(probe, PaperProbe):
        amplitude, decay = probe.amplitude, probe.decay
    elif isinstance(probe, NoProbe):
        amplitude, decay = 0.0, 0.0
    else:
        raise NotImplementedError(f"no NumPy probe for {type(probe).__name__}")
    if getattr(s.cost, "Q", None) is None:
        raise NotImplementedError("the NumPy reference implements a quadratic state cost xbar^T Q xbar only")
    if experiment.solver.method != "dopri5":
        raise NotImplementedError("the NumPy reference uses RK45, the counterpart of dopri5")
    return Problem(
        plant=kind, n=plant.n, m=plant.m, p=plant.p, theta_true=a(plant.theta_true), x_d=a(s.x_desired),
        x0=a(experiment.x0), exponents=a(s.basis.exponents), Q=a(s.cost.Q), R=a(s.cost.R),
        gamma_c=critic.gamma_c, c1=critic.c1, c2=critic.c2, gamma=critic.gamma, wc0=a(critic.initial_weights),
        wc_bound=critic.weight_bound, gamma_a=actor.gamma_a, gamma_a2=actor.gamma_a2, wa0=a(actor.initial_weights),
        wa_bound=actor.weight_bound, gamma_theta=est.gamma_theta, k_cl=est.k_cl, sigma2=est.sigma2,
        theta0=a(est.theta_hat0), theta_min=a(est.theta_min), theta_max=a(est.theta_max), band=est.projection_band,
        stack_size=est.stack_size, dt_stack=est.dt_stack, derivative=est.derivative, h=est.derivative_step,
        fe_threshold=est.fe_threshold, probe_amplitude=amplitude, probe_decay=decay,
        error_ratio=experiment.limits.error_ratio,
        t_final=experiment.t_final, dt_sample=experiment.dt_sample, rtol=experiment.solver.rtol,
        atol=experiment.solver.atol, **extra)


def compose(overrides=()):
    """The framework's composed Hydra config for these overrides."""
    import aac_torch as aac

    return aac.compose(*overrides)


def problem_from_overrides(overrides=()) -> tuple[Problem, object]:
    """(Problem, the framework's Experiment) from Hydra overrides, e.g. ["experiment=ibvs_paper", "batch.size=8"]."""
    from aac_torch.experiment import build
    from aac_torch.torch_settings import set_threads
    import torch

    cfg = compose(overrides)
    experiment = build(cfg)
    # as aac-run sets them: the run's threads, and its dtype for the framework's simulate() called directly here
    set_threads(cfg.threads, experiment.state_numbers)
    torch.set_default_dtype(experiment.dtype)
    return problem_from_experiment(experiment), experiment


# ----------------------------------------------------------------------------------------------------------------
# plants: g(x, theta) = G0(x) + G1(x) theta
# ----------------------------------------------------------------------------------------------------------------
def wmr_gain_parts(x: np.ndarray, p: Problem):
    """g = [[a cos psi, 0], [a sin psi, 0], [0, b]]: G0 = 0, G1 (B, 3, 2, 2)."""
    b = x.shape[0]
    g1 = np.zeros((b, 3, 2, 2))
    g1[:, 0, 0, 0] = np.cos(x[:, 2])
    g1[:, 1, 0, 0] = np.sin(x[:, 2])
    g1[:, 2, 1, 1] = 1.0
    return None, g1


def ibvs_gain_parts(x: np.ndarray, p: Problem):
    """Per point g_i = [[th, 0, -x1 th, -x1 x2, 1 + x1^2, -x2], [0, th, -x2 th, -1 - x2^2, x1 x2, x1]]."""
    b, k = x.shape[0], p.n_points
    x1, x2 = x[:, 0::2], x[:, 1::2]  # (B, k)
    g0 = np.zeros((b, k, 2, 6))
    g0[:, :, 0, 3], g0[:, :, 0, 4], g0[:, :, 0, 5] = -x1 * x2, 1 + x1 * x1, -x2
    g0[:, :, 1, 3], g0[:, :, 1, 4], g0[:, :, 1, 5] = -1 - x2 * x2, x1 * x2, x1
    translation = np.zeros((b, k, 2, 6))
    translation[:, :, 0, 0], translation[:, :, 0, 2] = 1.0, -x1
    translation[:, :, 1, 1], translation[:, :, 1, 2] = 1.0, -x2
    if p.per_point_depth:
        g1 = translation[..., None] * np.eye(k)[None, :, None, None, :]
        g1 = g1.reshape(b, 2 * k, 6, k)
    else:
        g1 = translation.reshape(b, 2 * k, 6, 1)
    return g0.reshape(b, 2 * k, 6), g1


PLANTS = {"wmr": wmr_gain_parts, "ibvs": ibvs_gain_parts}


# ----------------------------------------------------------------------------------------------------------------
# basis: monomials of xbar with an analytic Jacobian
# ----------------------------------------------------------------------------------------------------------------
class Monomials:
    def __init__(self, exponents: np.ndarray):
        self.E = np.asarray(exponents, dtype=np.float64)
        self.N, self.n = self.E.shape
        degrees = self.E.sum(axis=1)
        self.quadratic = bool(np.all(degrees == 2) and np.all(self.E == np.round(self.E)))
        if self.quadratic:
            # phi_k = xbar^T S_k xbar with S_k symmetric, so phi'_k = 2 S_k xbar: one matmul, D = 2 S (n, N*n)
            S = np.zeros((self.N, self.n, self.n))
            for k, row in enumerate(self.E.astype(int)):
                idx = np.flatnonzero(row)
                if len(idx) == 1:
                    S[k, idx[0], idx[0]] = 1.0
                else:
                    S[k, idx[0], idx[1]] = S[k, idx[1], idx[0]] = 0.5
            self.D = np.ascontiguousarray((2.0 * S).transpose(2, 0, 1).reshape(self.n, self.N * self.n))
        self.Em1 = np.clip(self.E - 1, 0, None)
        self.eye = np.eye(self.n, dtype=bool)

    def __call__(self, xbar: np.ndarray):
        """(phi (B, N), phi' (B, N, n))."""
        b = xbar.shape[0]
        if self.quadratic:
            jac = (xbar @ self.D).reshape(b, self.N, self.n)
            phi = 0.5 * np.einsum("bkn,bn->bk", jac, xbar)  # Euler: x . grad phi = 2 phi
            return phi, jac
        powers = xbar[:, None, :] ** self.E  # (B, N, n)
        derivs = self.E * xbar[:, None, :] ** self.Em1
        factors = np.where(self.eye, derivs[:, :, :, None], powers[:, :, None, :])  # (B, N, i, j)
        return powers.prod(-1), factors.prod(-1)


# ----------------------------------------------------------------------------------------------------------------
# projections (smooth; same definitions as aac_torch/learning/projection.py)
# ----------------------------------------------------------------------------------------------------------------
def project_ball(w: np.ndarray, rate: np.ndarray, radius: float, tolerance: float = 0.1) -> np.ndarray:
    sq = np.einsum("bk,bk->b", w, w)[:, None]
    f = ((1.0 + tolerance) * sq - radius ** 2) / (tolerance * radius ** 2)
    radial = np.einsum("bk,bk->b", w, rate)[:, None]
    active = (f > 0) & (radial > 0)
    if not active.any():  # the usual case: well inside the ball
        return rate
    correction = w * radial / np.maximum(sq, np.finfo(np.float64).tiny) * f
    return np.where(active, rate - correction, rate)


def project_box(v: np.ndarray, rate: np.ndarray, lower: np.ndarray, upper: np.ndarray, band: float) -> np.ndarray:
    width = (upper - lower) * band
    to_upper = np.clip((upper - v) / width, 0.0, 1.0)
    to_lower = np.clip((v - lower) / width, 0.0, 1.0)
    return rate * np.where(rate > 0, to_upper, to_lower)


def paper_probe(t, amplitude: float, decay: float):
    """amplitude e^(-decay t) (sin^2(pi t/5) cos(pi t/2) + sin^2(2 pi t/3) cos(0.1 t) + sin^2(-1.2 e^(-0.01 t))
    cos(0.5 t) + sin^5(e^(-0.1 t))), the same on every channel. t: a number or an array."""
    if amplitude == 0.0:
        return np.zeros_like(np.asarray(t, dtype=np.float64))
    shape = (np.sin(math.pi * t / 5) ** 2 * np.cos(math.pi * t / 2)
             + np.sin(2 * math.pi * t / 3) ** 2 * np.cos(0.1 * t)
             + np.sin(-1.2 * np.exp(-0.01 * t)) ** 2 * np.cos(0.5 * t)
             + np.sin(np.exp(-0.1 * t)) ** 5)
    return amplitude * np.exp(-decay * t) * shape


# ----------------------------------------------------------------------------------------------------------------
# the history stack (same rule as aac_torch/learning/history_stack.py)
# ----------------------------------------------------------------------------------------------------------------
class Stack:
    def __init__(self, size: int, batch: int, n: int, p: int):
        self.size, self.count = size, 0
        self.regressors = np.zeros((batch, size, n, p))
        self.targets = np.zeros((batch, size, n))
        self.times = np.full((batch, size), np.nan)
        self.replacements = np.zeros(batch, dtype=np.int64)
        self._refresh()

    def _refresh(self):
        r = self.regressors
        self.information = np.einsum("bmnp,bmnq->bpq", r, r)  # sum calY^T calY (B, p, p)
        self.correlation = np.einsum("bmnp,bmn->bp", r, self.targets)  # sum calY^T target (B, p)
        self.lambda_min = np.linalg.eigvalsh(self.information)[:, 0]

    def offer(self, regressor: np.ndarray, target: np.ndarray, time: float) -> np.ndarray:
        batch = regressor.shape[0]
        if self.count < self.size:
            self.regressors[:, self.count] = regressor
            self.targets[:, self.count] = target
            self.times[:, self.count] = time
            self.count += 1
            self._refresh()
            return np.ones(batch, dtype=bool)
        candidate = regressor.transpose(0, 2, 1) @ regressor  # (B, p, p)
        slots = self.regressors.transpose(0, 1, 3, 2) @ self.regressors  # (B, M, p, p)
        swapped = self.information[:, None] - slots + candidate[:, None]
        lam = np.linalg.eigvalsh(swapped)[..., 0]  # (B, M)
        best_slot = lam.argmax(axis=1)
        best_lambda = lam[np.arange(batch), best_slot]
        accept = best_lambda > self.lambda_min
        rows = np.flatnonzero(accept)
        if rows.size:
            cols = best_slot[rows]
            self.regressors[rows, cols] = regressor[rows]
            self.targets[rows, cols] = target[rows]
            self.times[rows, cols] = time
            self.replacements[rows] += 1
            self._refresh()
        return accept


# ----------------------------------------------------------------------------------------------------------------
# the closed loop
# ----------------------------------------------------------------------------------------------------------------
class ClosedLoop:
    """dy/dt of the stacked state y = [x (B, n), Wc (B, N), Wa (B, N), Gamma (B, N, N), theta_hat (B, p), J (B,)]."""

    def __init__(self, prob: Problem):
        self.prob = prob
        self.basis = Monomials(prob.exponents)
        self.gain_parts = PLANTS[prob.plant]
        self.B, n, N, p = prob.batch, prob.n, prob.N, prob.p
        sizes = [n, N, N, N * N, p, 1]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]) * self.B
        self.shapes = [(self.B, n), (self.B, N), (self.B, N), (self.B, N, N), (self.B, p), (self.B,)]
        self.R_inv = np.linalg.inv(prob.R)
        self.R_inv_T = np.ascontiguousarray(self.R_inv.T)
        self.Q_diag = np.diag(prob.Q) if np.allclose(prob.Q, np.diag(np.diag(prob.Q))) else None
        self.R_diag = np.diag(prob.R) if np.allclose(prob.R, np.diag(np.diag(prob.R))) else None
        self.stack = Stack(prob.stack_size, self.B, n, p)
        self.active = np.ones(self.B, dtype=bool)  # a run that ran away is frozen (its rates zero), as in the framework
        self.nfe = 0

    # state packing
    def unpack(self, y: np.ndarray):
        o = self.offsets
        return [y[o[i]:o[i + 1]].reshape(s) for i, s in enumerate(self.shapes)]

    def pack(self, parts) -> np.ndarray:
        return np.concatenate([np.ravel(part) for part in parts])

    def initial_state(self, x0: np.ndarray) -> np.ndarray:
        p, B, N = self.prob, self.B, self.prob.N
        gamma0 = np.broadcast_to(p.c2 * np.eye(N), (B, N, N))
        return self.pack([x0, np.broadcast_to(p.wc0, (B, N)), np.broadcast_to(p.wa0, (B, N)), gamma0,
                          np.broadcast_to(p.theta0, (B, p.p)), np.zeros(B)])

    # cost pieces
    def state_cost(self, xbar):
        if self.Q_diag is not None:
            return (xbar * xbar) @ self.Q_diag
        return np.einsum("bi,ij,bj->b", xbar, self.prob.Q, xbar)

    def control_cost(self, u):
        if self.R_diag is not None:
            return (u * u) @ self.R_diag
        return np.einsum("bi,ij,bj->b", u, self.prob.R, u)

    @staticmethod
    def gain(g0, g1, theta):
        """g(x, theta) (B, n, m) from the parts; theta (B, p) or (p,)."""
        g = np.matmul(g1, theta[..., None, :, None] if theta.ndim == 2 else theta[:, None])[..., 0]
        return g if g0 is None else g + g0

    def signals(self, t, x, wc, wa, theta):
        """Everything the laws need at one instant. t: a number or (B,) per row (sampling many times at once)."""
        p = self.prob
        xbar = x - p.x_d
        phi, jac = self.basis(xbar)  # (B, N), (B, N, n)
        g0, g1 = self.gain_parts(x, p)
        g_hat = self.gain(g0, g1, theta)  # (B, n, m)
        phi_gain = jac @ g_hat  # phi' g(x, theta_hat) (B, N, m)
        u_hat = -0.5 * (np.matmul(wa[:, None, :], phi_gain)[:, 0]) @ self.R_inv_T  # (B, m)
        probe = paper_probe(t, p.probe_amplitude, p.probe_decay)
        u = u_hat + (probe[:, None] if np.ndim(probe) else probe)
        w = np.matmul(phi_gain, u_hat[:, :, None])[..., 0]  # (B, N)
        delta = np.einsum("bk,bk->b", wc, w) + self.state_cost(xbar) + self.control_cost(u_hat)
        return dict(xbar=xbar, phi=phi, jac=jac, g0=g0, g1=g1, phi_gain=phi_gain, u_hat=u_hat, u=u, w=w,
                    delta=delta)

    def true_derivative(self, s):
        g_true = self.gain(s["g0"], s["g1"], self.prob.theta_true)
        return np.matmul(g_true, s["u"][:, :, None])[..., 0]

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        self.nfe += 1
        p = self.prob
        x, wc, wa, gam, theta, _ = self.unpack(y)
        s = self.signals(t, x, wc, wa, theta)
        w, delta, phi_gain, u_hat = s["w"], s["delta"], s["phi_gain"], s["u_hat"]
        xdot = self.true_derivative(s)
        # critic (eq:wCHatUpdate, eq:GammaUpdate)
        gw = np.matmul(gam, w[:, :, None])[..., 0]  # Gamma w (B, N)
        normaliser = 1.0 + p.c1 * np.einsum("bk,bk->b", w, gw)
        wc_rate = project_ball(wc, -p.gamma_c * gw * (delta / normaliser)[:, None], p.wc_bound)
        gamma_rate = (-p.gamma / normaliser)[:, None, None] * (gw[:, :, None] * gw[:, None, :])
        # actor (eq:wAHatUpdate), g_phi (Wa - Wc) = phi_gain R^-1 phi_gain^T (Wa - Wc)
        gap = wa - wc
        v = np.matmul(gap[:, None, :], phi_gain)[:, 0] @ self.R_inv_T  # (B, m)
        g_phi_gap = np.matmul(phi_gain, v[:, :, None])[..., 0]
        scale = p.gamma_a * delta / np.sqrt(1.0 + np.einsum("bk,bk->b", w, w))
        wa_rate = project_ball(wa, -scale[:, None] * g_phi_gap - p.gamma_a2 * gap, p.wa_bound)
        # estimator (eq:thetaHatDot / eq:ParameterUpdateSigmaMod): Y^T (u^T kron Wc^T phi')^T = gradV^T dg/dth u_hat
        grad_v = np.matmul(wc[:, None, :], s["jac"])[:, 0]  # phi'^T Wc (B, n)
        gradient = p.gamma_theta * np.einsum("bn,bnmp,bm->bp", grad_v, s["g1"], u_hat, optimize=False)
        st = self.stack
        excited = (st.lambda_min > p.fe_threshold)[:, None]
        concurrent = p.k_cl * p.gamma_theta * (st.correlation - np.matmul(st.information, theta[:, :, None])[..., 0])
        theta_rate = project_box(theta, gradient + np.where(excited, concurrent, -p.sigma2 * theta),
                                 p.theta_min, p.theta_max, p.band)
        j_rate = self.state_cost(s["xbar"]) + self.control_cost(s["u"])
        rates = [xdot, wc_rate, wa_rate, gamma_rate, theta_rate, j_rate]
        if not self.active.all():
            rates = [r * self.active.reshape((-1,) + (1,) * (r.ndim - 1)) for r in rates]
        return np.concatenate([r.ravel() for r in rates])

    def sample(self, times: np.ndarray, ys: np.ndarray) -> dict:
        """Logged signals at S times, all at once: ys (D, S) -> entries (B, S, ...)."""
        S, B = len(times), self.B
        parts = [part.reshape(-1, S) for part in np.split(ys, self.offsets[1:-1], axis=0)]
        # each part is (B * k, S) in C order of (B, k): move S next to B and flatten to rows (S * B)
        shaped = [part.reshape(s + (S,)) for part, s in zip(parts, self.shapes)]
        rows = [np.moveaxis(a, -1, 0).reshape((S * B,) + a.shape[1:-1]) for a in shaped]  # (S*B, ...)
        x, wc, wa, _, theta, j = rows
        t_rows = np.repeat(times, B)
        s = self.signals(t_rows, x, wc, wa, theta)
        value = np.einsum("bk,bk->b", wc, s["phi"])
        out = {"x": x, "xbar": s["xbar"], "u": s["u"], "u_hat": s["u_hat"], "Wc": wc, "Wa": wa, "theta_hat": theta,
               "value": value, "bellman_error": s["delta"], "J": j,
               "lambda_min": np.tile(self.stack.lambda_min, S)}
        return {k: np.moveaxis(v.reshape((S, B) + v.shape[1:]), 0, 1) for k, v in out.items()}

    def record(self, t: float, y_centre: np.ndarray, x_stencil: list[np.ndarray]):
        """Offer the stack one point per run at time t (the regressor from the APPLIED control, probe included)."""
        p = self.prob
        x, wc, wa, _, theta, _ = self.unpack(y_centre)
        s = self.signals(t, x, wc, wa, theta)
        stencil = STENCILS[p.derivative]
        if stencil is None:
            xdot = self.true_derivative(s)
        else:
            xdot = sum(wt * xs for wt, xs in zip(stencil[1], x_stencil)) / p.h
        u = s["u"]
        calY = np.einsum("bnmp,bm->bnp", s["g1"], u)
        drift = 0.0 if s["g0"] is None else np.matmul(s["g0"], u[:, :, None])[..., 0]
        self.stack.offer(calY, xdot - drift, t)


def _grid(start: float, stop: float, step: float) -> np.ndarray:
    count = int(math.floor((stop - start) / step + 1e-9))
    return np.round(start + step * np.arange(count + 1), _TIME_DECIMALS)


@dataclass
class Result:
    final: dict  # x, Wc, Wa, Gamma, theta_hat, J: batch first
    samples: dict | None
    nfe: int
    segments: int
    wall_time_s: float
    stack: Stack
    active: np.ndarray  # (B,) False for the runs frozen after running away


def simulate(prob: Problem, samples: bool = True) -> Result:
    """Integrate [0, t_final] segment by segment between stack recordings, as aac_torch/simulation.py does."""
    loop = ClosedLoop(prob)
    stencil = STENCILS[prob.derivative]
    offsets = np.asarray([0.0]) if stencil is None else np.asarray(stencil[0]) * prob.h
    t_end = round(float(prob.t_final), _TIME_DECIMALS)
    sample_times = _grid(0.0, t_end, prob.dt_sample)
    recording_times = _grid(0.0, t_end, prob.dt_stack)[1:]
    boundaries = np.union1d(recording_times, [0.0, t_end])
    recording_set = set(recording_times.tolist())
    started = time.perf_counter()
    y = loop.initial_state(prob.x0)
    initial_error = np.linalg.norm(prob.x0 - prob.x_d, axis=1)
    chunks = [loop.sample(np.array([0.0]), y[:, None])] if samples else []
    segments = 0
    for a, b in zip(boundaries[:-1], boundaries[1:]):
        recording = float(b) in recording_set
        record_at = b - offsets.max()
        stencil_times = np.round(record_at + offsets, _TIME_DECIMALS) if recording else np.empty(0)
        in_segment = sample_times[(sample_times > a) & (sample_times <= b)] if samples else np.empty(0)
        request = np.unique(np.concatenate([[b], in_segment, stencil_times]))
        while True:  # again without the runs that ran away in this segment (limits.error_ratio), as the framework
            sol = solve_ivp(loop.rhs, (float(a), float(b)), y, method="RK45", t_eval=request, rtol=prob.rtol,
                            atol=prob.atol)
            segments += 1
            if sol.status != 0:
                raise RuntimeError(f"solve_ivp failed on [{a}, {b}]: {sol.message}")
            x_at = sol.y[loop.offsets[0]:loop.offsets[1]].reshape(loop.B, prob.n, -1)
            ran_away = (np.linalg.norm(x_at - prob.x_d[:, None], axis=1) > prob.error_ratio * initial_error[:, None])
            newly = ran_away.any(axis=1) & loop.active
            if not newly.any():
                break
            loop.active &= ~newly
        at = {t: sol.y[:, i] for i, t in enumerate(request.tolist())}
        if in_segment.size:
            chunks.append(loop.sample(in_segment, sol.y[:, np.searchsorted(request, in_segment)]))
        y = at[float(b)]
        if recording:
            x_stencil = [loop.unpack(at[t])[0] for t in stencil_times.tolist()]
            centre = stencil_times[int(np.flatnonzero(offsets == 0.0)[0])]
            loop.record(float(record_at), at[float(centre)], x_stencil)
    wall = time.perf_counter() - started
    x, wc, wa, gam, theta, j = (np.array(part) for part in loop.unpack(y))
    out = None
    if samples:
        out = {k: np.concatenate([c[k] for c in chunks], axis=1) for k in chunks[0]}
        out["t"] = np.concatenate([[0.0]] + [sample_times[(sample_times > a) & (sample_times <= b)]
                                             for a, b in zip(boundaries[:-1], boundaries[1:])])
    return Result(final=dict(x=x, Wc=wc, Wa=wa, Gamma=gam, theta_hat=theta, J=j), samples=out, nfe=loop.nfe,
                  segments=segments, wall_time_s=wall, stack=loop.stack, active=loop.active)


# ----------------------------------------------------------------------------------------------------------------
# comparison with the framework
# ----------------------------------------------------------------------------------------------------------------
FINAL_KEYS = ("x", "Wc", "Wa", "theta_hat")


def framework_final(result) -> dict:
    fs = result.final_state
    return {"x": fs.x, "Wc": fs.Wc, "Wa": fs.Wa, "Gamma": fs.Gamma, "theta_hat": fs.theta_hat, "J": fs.J}


def max_differences(numpy_final: dict, torch_final: dict, keys=FINAL_KEYS) -> dict:
    """Max absolute difference per entry (over the batch and the components)."""
    return {k: float(np.max(np.abs(numpy_final[k] - torch_final[k].detach().cpu().numpy()))) for k in keys}


def main(argv):
    from aac_torch.simulation import simulate as torch_simulate

    prob, experiment = problem_from_overrides(argv)
    torch_result = torch_simulate(experiment.system, experiment.x0, experiment.t_final, experiment.dt_sample,
                                  experiment.solver)
    ref = simulate(prob)
    diffs = max_differences(ref.final, framework_final(torch_result), FINAL_KEYS + ("J", "Gamma"))
    print(f"overrides {argv} | B {prob.batch} | t_final {prob.t_final} s")
    print(f"numpy    : wall {ref.wall_time_s:.3f} s, nfe {ref.nfe}, segments {ref.segments}, "
          f"theta_hat[0] {ref.final['theta_hat'][0]}, replacements {ref.stack.replacements[:4]}")
    print(f"framework: wall {torch_result.wall_time_s:.3f} s, nfe {torch_result.nfe}, "
          f"theta_hat[0] {torch_result.final_state.theta_hat[0].tolist()}, "
          f"replacements {torch_result.stack.replacements[:4].tolist()}")
    print("max |numpy - framework| at t_final:", {k: f"{v:.2e}" for k, v in diffs.items()})


if __name__ == "__main__":
    main(sys.argv[1:])
