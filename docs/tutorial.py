# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # Tutorial: a plant of your own, two value-function bases
#
# `aac_torch` regulates drift-free plants whose input gain is unknown but linear in a few parameters,
#
#     xdot = g(x, theta) u,        vec(g) = Y(x) theta,
#
# with an actor-critic that learns an approximately optimal feedback for the cost
# `J = int_0^T (xbar^T Q xbar + u^T R u) dt` (`xbar = x - x_d`) while a concurrent-learning estimator learns theta.
# The critic approximates the value function as `V_hat = Wc^T phi(xbar)` on a fixed basis phi, and the actor's
# control is `u_hat = -1/2 R^-1 g(x, theta_hat)^T phi'(xbar)^T Wa`.
#
# This tutorial
#
# 1. writes a new plant in a few lines of Python (a subclass of `aac.DriftFreePlant`),
# 2. wires the closed loop by hand from the public classes and runs it twice, once on a quadratic polynomial basis
#    and once on Gaussian radial basis functions,
# 3. compares the two runs in a table and a figure,
# 4. and runs the same experiment again from the packaged Hydra configs (`aac.compose` + `aac.build`).
#
# It is a [jupytext](https://jupytext.readthedocs.io) "percent" script: open it as a notebook
# (`jupytext --to notebook docs/tutorial.py`, or directly in JupyterLab with jupytext installed), or run it as a
# plain script, `python docs/tutorial.py`, in a few seconds. The figure goes to the folder named by the environment
# variable `AAC_TUTORIAL_OUTPUT` (a temporary folder when it is not set; the script prints where).

# %%
import os
import sys
import tempfile
import time
from pathlib import Path

import matplotlib

if "ipykernel" not in sys.modules:  # a plain script saves its figure and never opens a window: no display needed
    matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch

import aac_torch as aac

# %% [markdown]
# ## Why float64
#
# The classes make their tensors (the true parameters, the cost matrices, the basis's constants, the initial
# weights and estimates) in torch's **default dtype at the moment they are built**. `aac.run` switches the default
# dtype to `Experiment.dtype` (float64 unless you say otherwise) only while it runs, and it converts nothing that
# already exists: a closed loop built in torch's own default, float32, would run entirely in float32. That loses
# accuracy the laws need (the centred bases subtract O(1) numbers to leave O(|xbar|^2) ones, and the estimator's
# least-squares term compares measured and predicted derivatives). `aac.build` takes care of this itself (the config's
# `dtype`, float64 by default, while it builds); by hand, set it first:

# %%
torch.set_default_dtype(torch.float64)

# %% [markdown]
# ## 1. The plant
#
# A two-axis stage whose second motor is mounted at an angle that turns with the first axis, so that it also pushes
# along the first axis. Both motor gains a and b are unknown:
#
#     x1_dot = a u1 + 0.5 b sin(x1) u2
#     x2_dot =                  b u2,            theta = (a, b).
#
# So `g(x, theta) = [[a, 0.5 b sin x1], [0, b]]`, with determinant `a b`: full rank wherever a and b are nonzero,
# which the estimator keeps true by projecting theta_hat into a box away from zero.
#
# `vec` is the **column-major** vectorisation: `vec(g) = (g11, g21, g12, g22) = (a, 0, 0.5 b sin x1, b)`. Written as
# `Y(x) theta` with `theta = (a, b)`, `Y(x)` is the 4 x 2 matrix with `Y[0, 0] = 1`, `Y[2, 1] = 0.5 sin x1` and
# `Y[3, 1] = 1`, zeros elsewhere.
#
# A plant subclasses `aac.DriftFreePlant`, gives its sizes `n` (states), `m` (inputs) and `p` (parameters) to
# `super().__init__`, registers the true parameters with `set_theta_true` (only the simulated plant uses them; the
# controller sees theta_hat) and implements `regressor(x)`: `Y(x)` for a batch of states, shape `(B, n*m, p)`.
# Every tensor carries a leading batch dimension B.

# %%
class SkewedStage(aac.DriftFreePlant):
    """x1_dot = a u1 + 0.5 b sin(x1) u2, x2_dot = b u2, with unknown motor gains theta = (a, b)."""

    state_names = ("x_1", "x_2")
    input_names = ("u_1", "u_2")
    param_names = ("a", "b")

    def __init__(self, a: float = 2.0, b: float = 0.7):
        super().__init__(n=2, m=2, p=2)
        self.set_theta_true([a, b])

    def regressor(self, x: torch.Tensor) -> torch.Tensor:
        y = x.new_zeros(x.shape[0], 4, 2)  # (B, n*m, p); rows are vec(g)'s entries g11, g21, g12, g22
        y[:, 0, 0] = 1.0                   # g11 = a
        y[:, 2, 1] = 0.5 * torch.sin(x[:, 0])  # g12 = 0.5 b sin x1
        y[:, 3, 1] = 1.0                   # g22 = b
        return y


# %% [markdown]
# A quick check that the regressor says what we meant: `plant.gain(x, theta)` rebuilds `g` from `Y(x) theta`
# (undoing the column-major vec), which should equal the matrix written by hand.

# %%
THETA_TRUE = (2.0, 0.7)
plant = SkewedStage(*THETA_TRUE)
x_check = torch.tensor([[0.8, -0.3], [-1.2, 2.0]])  # two states, (B, n)
a, b = THETA_TRUE
by_hand = torch.stack([torch.tensor([[a, 0.5 * b * np.sin(x1)], [0.0, b]]) for x1 in x_check[:, 0].tolist()])
from_regressor = plant.gain(x_check, plant.theta_true)
print("g(x, theta) from Y(x) theta:\n", from_regressor)
assert torch.allclose(from_regressor, by_hand), "the regressor does not give the intended g"
print("det g =", torch.linalg.det(from_regressor).tolist(), "(= a b = %g)" % (a * b))

# %% [markdown]
# ## 2. The closed loop, by hand
#
# The wiring is the one `aac.build` does from a config (`aac_torch/experiment.py`): the basis takes `n_inputs` from
# the plant, the cost `n` and `m`, the actor shares the critic's basis and takes the cost's `R`, the estimator takes
# `p`. The settings live in plain dicts, so that section 4 can hand exactly the same numbers to the config route.
#
# * Cost: `Q = diag(2, 1)`, `R = I`.
# * Critic and actor: both start from weights 1 on every feature (`V_hat(0) = x1^2 + x1x2 + x2^2` on the polynomial
#   basis, a positive definite guess, so the first policy already stabilises); the actor follows the critic at rate
#   `gamma_a2 = 0.5`.
# * Estimator: theta_hat starts at (1, 1), far from (2, 0.7); the concurrent-learning gain `k_cl = 100` makes the
#   recorded history stack dominate once it is exciting.
# * Probe: two decaying sines per input (different frequencies on each), added to the actor's control so that the
#   critic's regressor and the history stack are exciting early on; by the end of the run it has faded below 1%.

# %%
COST = dict(Q=[2.0, 1.0], R=1.0)
CRITIC = dict(gamma_c=10.0, initial_weights=1.0)
ACTOR = dict(gamma_a2=0.5, initial_weights=1.0)
ESTIMATOR = dict(k_cl=100.0, theta_hat0=[1.0, 1.0])
PROBE = dict(amplitudes=[[0.3, 0.2], [0.3, 0.2]], frequencies=[[1.3, 3.1], [1.9, 4.3]], decay=0.5)
X0, X_D = [1.5, -1.0], [0.0, 0.0]
T_FINAL, DT_SAMPLE = 10.0, 0.05

# the two bases: name -> (class, its arguments other than n_inputs)
BASES = {
    # the full quadratic basis in the two errors: x1^2, x1x2, x2^2
    "polynomial": (aac.PolynomialBasis, dict(degrees=[2])),
    # a 3 x 3 grid of Gaussians over xbar in [-2, 2]^2 (centres at z in {-1, 0, 1}^2, z = xbar / scale), centred so
    # that phi(0) = 0 and phi'(0) = 0, and calibrated so that weights of 1 start from the polynomial basis's V_hat
    # near the goal
    "rbf": (aac.RBFBasis, dict(layout="grid", counts=3, scale=2.0)),
}


def experiment(basis_name: str) -> aac.Experiment:
    """A fresh closed loop on the named basis, with the settings above."""
    plant = SkewedStage(*THETA_TRUE)
    basis_class, basis_arguments = BASES[basis_name]
    basis = basis_class(n_inputs=plant.n, **basis_arguments)
    cost = aac.Cost(plant.n, plant.m, **COST)
    critic = aac.Critic(basis, **CRITIC)
    actor = aac.Actor(basis, R=cost.R, **ACTOR)
    estimator = aac.ConcurrentLearningEstimator(n_params=plant.p, **ESTIMATOR)
    probe = aac.SinesProbe(**PROBE)
    system = aac.ClosedLoop(plant, basis, cost, critic, actor, estimator, probe, torch.tensor(X_D))
    return aac.Experiment(system=system, x0=torch.tensor([X0]), t_final=T_FINAL, dt_sample=DT_SAMPLE)  # x0: (B, n)


# %% [markdown]
# `aac.run` integrates the closed loop (adaptive Dormand-Prince by default) and returns a `Result`: `.metrics`, a dict
# of final figures with one entry per run of the batch (here a batch of one), and `.trajectory`, a dict of numpy
# arrays sampled every `dt_sample`: `t` (T,), then batch first `x` (B, T, n), `xbar`, `u`, `theta_hat` (B, T, p),
# `Wc`, `Wa` (B, T, N), `value`, `J` (B, T), ...

# %%
results, wall = {}, {}
for name in BASES:
    exp = experiment(name)
    start = time.perf_counter()
    results[name] = aac.run(exp, progress=False)
    wall[name] = time.perf_counter() - start
    print(f"{name}: {exp.system.basis.n_features} features, status {results[name].metrics['status']}, "
          f"{wall[name]:.1f} s")

# %% [markdown]
# ## 3. The comparison
#
# `final_state_error` is `|xbar(T)|`; `theta_hat` is the estimate at T against the true (2, 0.7); `J` is the cost
# accumulated over the run, probe included.

# %%
print(f"{'basis':<11} {'N':>3} {'status':<7} {'|xbar(0)|':>9} {'|xbar(T)|':>9} {'ratio':>8} "
      f"{'a_hat':>8} {'b_hat':>8} {'|th err|':>8} {'J(T)':>7} {'FE at':>6}")
for name, result in results.items():
    m, traj = result.metrics, result.trajectory
    initial = float(np.linalg.norm(traj["xbar"][0, 0]))
    a_hat, b_hat = m["theta_hat"][0]
    print(f"{name:<11} {traj['Wc'].shape[-1]:>3} {m['status']:<7} {initial:>9.4f} {m['final_state_error'][0]:>9.2e} "
          f"{m['error_ratio'][0]:>8.1e} {a_hat:>8.5f} {b_hat:>8.5f} {m['theta_error'][0]:>8.1e} "
          f"{m['cost'][0]:>7.4f} {m['fe_time'][0]:>5.2f}s")
print(f"{'true':<11} {'':>3} {'':<7} {'':>9} {'':>9} {'':>8} {THETA_TRUE[0]:>8.5f} {THETA_TRUE[1]:>8.5f}")
print()
for name, result in results.items():  # one line per basis, easy to read back by a program
    m, initial = result.metrics, np.linalg.norm(result.trajectory["xbar"][0, 0])
    print(f"basis={name} status={m['status']} initial_state_error={initial:.6g} "
          f"final_state_error={m['final_state_error'][0]:.6g} theta_hat={m['theta_hat'][0][0]:.6f},"
          f"{m['theta_hat'][0][1]:.6f} cost={m['cost'][0]:.6g}")

# %% [markdown]
# Both runs regulate the stage (|xbar| drops by three orders of magnitude in 10 s) and learn theta to about six
# digits: once the history stack is exciting (the "FE at" column: finite excitation, here after 0.15 s), the
# concurrent-learning term pins theta_hat to the values that explain the recorded derivatives, whatever basis the
# critic uses. The bases differ in the policy they learn: this plant's optimal value function is not exactly
# quadratic (the `sin x1` coupling), so the 3-term polynomial basis cannot represent it, while the 9 Gaussians span
# more shapes; here the RBF run ends with the slightly lower cost J. The price is a bigger critic (Gamma is N x N).

# %%
output = Path(os.environ.get("AAC_TUTORIAL_OUTPUT") or tempfile.mkdtemp(prefix="aac_tutorial_"))
output.mkdir(parents=True, exist_ok=True)

fig, (ax_state, ax_theta) = plt.subplots(1, 2, figsize=(11, 4))
styles = {"polynomial": "-", "rbf": "--"}
for name, result in results.items():
    traj = result.trajectory
    t = traj["t"]
    ax_state.semilogy(t, np.linalg.norm(traj["xbar"][0], axis=-1), styles[name], label=name)
    for k, (parameter, colour) in enumerate(zip(plant.param_names, ("C0", "C3"))):
        ax_theta.plot(t, traj["theta_hat"][0, :, k], styles[name], color=colour, label=f"{parameter}_hat ({name})")
for parameter, value in zip(plant.param_names, THETA_TRUE):
    ax_theta.axhline(value, color="k", linewidth=0.8, linestyle=":")
ax_state.set(xlabel="t (s)", ylabel="|x - x_d|", title="regulation error")
ax_theta.set(xlabel="t (s)", ylabel="theta_hat", title="parameter estimates (dotted: true a, b)")
ax_theta.set_xlim(0, 2)  # theta_hat settles within the first two seconds: zoom in on them
ax_state.legend()
ax_theta.legend(fontsize=8)
fig.tight_layout()
figure_path = output / "tutorial_bases.png"
fig.savefig(figure_path, dpi=100)
print(f"figure: {figure_path}")

# %% [markdown]
# ## 4. The same run from the packaged configs
#
# `aac.compose` gives the config that `aac-run` would run, with overrides in Hydra's syntax; `aac.build` turns it
# into an `Experiment` (in the config's dtype, whatever torch's default is). Each config node takes the keyword
# arguments of the class it builds, so the dicts above become overrides as they are. `~experiment` drops the
# packaged default experiment (the paper's robot), leaving every class's own defaults, as in section 2.
#
# A plant of your own is any importable `_target_`. In this script (and in a notebook) the class lives in the
# module `__main__`; in a project, put it in a module of its own and name that (see `examples/own_plant/`).

# %%
def overrides(node: str, settings: dict) -> list[str]:
    return [f"{node}.{key}={value}" for key, value in settings.items()]


cfg = aac.compose("~experiment", "basis=polynomial", "probing=sines",
                  f"t_final={T_FINAL}", f"dt_sample={DT_SAMPLE}", f"x0={X0}", f"x_d={X_D}",
                  *overrides("cost", COST), *overrides("critic", CRITIC), *overrides("actor", ACTOR),
                  *overrides("estimator", ESTIMATOR), *overrides("probing", PROBE))
cfg.plant = {"_target_": f"{SkewedStage.__module__}.{SkewedStage.__qualname__}", "a": THETA_TRUE[0],
             "b": THETA_TRUE[1]}
from_config = aac.run(aac.build(cfg), progress=False)
m, by_hand = from_config.metrics, results["polynomial"].metrics


def finals(metrics: dict) -> list[float]:
    return [metrics["final_state_error"][0], metrics["cost"][0], *metrics["theta_hat"][0]]


difference = max(abs(p - q) for p, q in zip(finals(m), finals(by_hand)))
print(f"config_route basis=polynomial status={m['status']} final_state_error={m['final_state_error'][0]:.6g} "
      f"cost={m['cost'][0]:.6g} difference_from_by_hand={difference:.3g}")

# %% [markdown]
# The two routes give the same run. From here:
#
# * `aac.run(experiment, output_dir="runs/tutorial")` writes the run folder `aac-run` writes (metrics.json,
#   trajectory.npz, TensorBoard events, figures);
# * `aac.MLPBasis(n_inputs=2, hidden=[16], scale=2.0)` is a third basis to try (fixed random softplus features);
# * `x0=torch.tensor([[1.5, -1.0], [-1.0, 2.0], ...])` runs a batch of initial states in one integration.
