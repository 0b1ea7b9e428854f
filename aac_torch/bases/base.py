"""The basis interface shared by every value-function approximator."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from aac_torch.errors import ConfigError, dtype_name


class Basis(nn.Module):
    """Features phi(xbar) of the critic V_hat = Wc^T phi and of the actor.

    Subclasses set ``n_inputs`` and ``n_features`` and implement :meth:`forward` (B, N) and :meth:`jacobian`
    (B, N, n), the latter analytically: the laws' rates evaluate it at every solver stage, and phi only where a
    sample logs V_hat (:meth:`features_and_jacobian`, for a basis that shares work between the two).
    """

    n_inputs: int
    n_features: int

    def forward(self, xbar: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def jacobian(self, xbar: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def features_and_jacobian(self, xbar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(phi, phi'), for bases that share work between the two."""
        return self(xbar), self.jacobian(xbar)

    def feature_names(self) -> list[str]:
        return [f"phi{k}" for k in range(self.n_features)]

    def feature_labels(self, variables: Sequence[str] | None = None) -> list[str]:
        """The features as mathtext (without the $) for figure legends: ``\\phi_{k}`` (1-based) unless a subclass
        names its terms.

        Parameters
        ----------
        variables : sequence of str, optional
            Mathtext names of the n inputs xbar_i (e.g. the plant's barred state names); default ``\\bar{x}_{i}``.
        """
        return [rf"\phi_{{{k + 1}}}" for k in range(self.n_features)]

    def extra_repr(self) -> str:
        return f"n_inputs={self.n_inputs}, n_features={self.n_features}"

    def check_contract(self, n_inputs: int, xbar: torch.Tensor | None = None) -> None:
        """Raise a ConfigError unless the basis takes ``n_inputs`` inputs and has a positive integer n_features,
        and, given errors ``xbar`` (B, n), unless phi(xbar) is (B, N), its Jacobian (B, N, n) and both finite (also
        through :meth:`features_and_jacobian`, which the samples call; the rates call :meth:`jacobian`), and unless
        phi' is the derivative of phi (:meth:`_check_jacobian_by_autograd`: for a basis of one's own; the project's
        set ``jacobian_tested``). Each error is on the name of the attribute or method that breaks the contract."""
        if getattr(self, "n_inputs", None) != n_inputs:
            raise ConfigError("n_inputs", f"the plant's n = {n_inputs} (the builder passes it)",
                              getattr(self, "n_inputs", None))
        count = getattr(self, "n_features", None)
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise ConfigError("n_features", "a positive integer, the number of features N", count)
        if xbar is None:
            return
        batch = xbar.shape[0]
        with torch.no_grad():
            for name, value in [("forward", lambda: self(xbar)), ("jacobian", lambda: self.jacobian(xbar)),
                                ("features_and_jacobian", lambda: self.features_and_jacobian(xbar))]:
                shapes = {"forward": [(batch, count)], "jacobian": [(batch, count, n_inputs)],
                          "features_and_jacobian": [(batch, count), (batch, count, n_inputs)]}[name]
                what = {"forward": "phi(xbar) of shape (B, N)", "jacobian": "phi'(xbar) of shape (B, N, n)",
                        "features_and_jacobian": "(phi (B, N), phi' (B, N, n))"}[name]
                expected = f"{what} = {shapes if len(shapes) > 1 else shapes[0]} for xbar {tuple(xbar.shape)}, finite"
                try:
                    got = value()
                except Exception as error:  # noqa: BLE001 - a user's basis failing on its contract is a config problem
                    lines = str(error).strip().splitlines()
                    raise ConfigError(name, expected, type(error).__name__ + (f": {lines[0]}" if lines else "")) \
                        from None
                parts = list(got) if isinstance(got, tuple) else [got]
                if not all(isinstance(part, torch.Tensor) for part in parts):
                    raise ConfigError(name, expected, [type(part).__name__ for part in parts])
                if [tuple(part.shape) for part in parts] != shapes:
                    shown = [tuple(part.shape) for part in parts]
                    raise ConfigError(name, expected, shown if len(shown) > 1 else shown[0])
                wrong = next((part.dtype for part in parts if part.dtype != xbar.dtype), None)
                if wrong is not None:  # it fails later, at a sample, as "expected scalar type Float but found Double"
                    raise ConfigError(name, f"{what} in {dtype_name(xbar.dtype)} (the run's dtype)",
                                      dtype_name(wrong))
                if not all(torch.isfinite(part).all() for part in parts):
                    raise ConfigError(name, expected, "non-finite values")
            # the rates read phi' from the one, the samples from the other: they must be the same phi'
            alone, shared = self.jacobian(xbar), self.features_and_jacobian(xbar)[1]
            gap = (alone - shared).abs().max().item()
            if not gap <= 1e-9 * max(1.0, shared.abs().max().item()):
                raise ConfigError("jacobian", "phi'(xbar) equal to the second part of features_and_jacobian(xbar)",
                                  f"max difference {gap:.3g}")
        if not type(self).__dict__.get("jacobian_tested", False):  # the project's own are, in tests/test_bases.py
            self._check_jacobian_by_autograd(xbar, alone)

    def _check_jacobian_by_autograd(self, xbar: torch.Tensor, jacobian: torch.Tensor) -> None:
        """phi'(xbar) against autograd's derivative of phi, projected on two fixed directions of the features:
        d(v . phi)/dxbar = v . phi', two backward passes whatever N. A Jacobian written by hand with a wrong sign or
        index would otherwise learn wrong without a word. A forward that autograd cannot follow is not compared."""
        generator = torch.Generator().manual_seed(0)
        # simulate checks under inference mode: every tensor autograd saves is made outside it, here (a direction made
        # before was an inference tensor, autograd refused it, and the check was skipped without a word)
        with torch.inference_mode(False), torch.enable_grad():
            directions = torch.randn(2, jacobian.shape[1], generator=generator).to(jacobian)
            x = xbar.detach().clone().requires_grad_(True)
            phi = self(x)
            if not phi.requires_grad:  # no graph to x (a forward in NumPy, detached): nothing to compare
                return
            try:
                derived = [torch.autograd.grad((phi * v).sum(), x, retain_graph=True)[0] for v in directions]
            except RuntimeError:  # a graph autograd cannot go back through (an op without a derivative)
                return
        written = torch.einsum("kf,bfn->kbn", directions, jacobian.detach())
        gap = (torch.stack(derived) - written).abs().max().item()
        tolerance = torch.finfo(jacobian.dtype).eps ** 0.5 * max(1.0, written.abs().max().item())
        if not gap <= tolerance:
            raise ConfigError("jacobian", "phi'(xbar), the derivative of forward(xbar) (as autograd finds it)",
                              f"max difference {gap:.3g} along two directions of the features")


class CentredBasis(Basis):
    """A basis built from raw features phi (e.g. radial or network ones), centred at the goal and calibrated:

        phi_c(xbar) = diag(gains) (phi(xbar) - phi(0) - phi'(0) xbar),      phi_c' = diag(gains) (phi' - phi'(0)).

    Then phi_c(0) = 0 and phi_c'(0) = 0, so V_hat(0) = 0 and u_hat(0) = 0 at the goal, and phi_c = O(|xbar|^2) there,
    the order a value function with its minimum at the goal has. Centring takes only constants and linear functions
    out of the span, and the gains change no span: they fix what a broadcast initial weight means. With
    ``calibrate`` the gains make the summed features curve at the goal like the summed full quadratic monomial basis
    (the paper's choice in both experiments): sum_k phi_c,k = 1/2 xbar^T (I + 1 1^T) xbar + O(|xbar|^3), so a scalar
    Wc(0) or Wa(0) starts near the goal from the same V_hat and policy as on the polynomial basis. Raw features do
    not give that on their own: a sum of Gaussians or of tanh units curves either way, and in the WMR experiment a
    sum with the wrong curvature sends the robot off (measured with calibrate false). The gains are the least-norm
    solution; a feature with no curvature at the goal gets gain 0, i.e. drops out. Keep float64: the centring
    subtracts O(1) numbers to leave O(|xbar|^2) ones.

    Subclasses set ``n_inputs`` and ``n_features``, implement :meth:`raw_features_and_jacobian` and call
    :meth:`centre` last in ``__init__``.
    """

    def raw_features_and_jacobian(self, xbar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The uncentred (phi (B, N), phi' (B, N, n))."""
        raise NotImplementedError

    def centre(self, calibrate: bool, key: str = "calibrate") -> None:
        """Store phi(0), phi'(0) and the gains (all ones without ``calibrate``); ``key`` names the argument that
        asked for the calibration, in the error of a basis that cannot reach it."""
        zero = torch.zeros(1, self.n_inputs, dtype=torch.get_default_dtype())
        phi0, jac0 = self.raw_features_and_jacobian(zero)
        self.register_buffer("phi0", phi0[0])
        self.register_buffer("jac0", jac0[0])
        gains = torch.ones(self.n_features, dtype=zero.dtype)
        if calibrate:
            if torch.is_inference_mode_enabled():
                raise RuntimeError("build a calibrated basis outside torch.inference_mode(): it differentiates phi'")
            # the Hessians at the goal, once, by autograd through the analytic Jacobian: (N, n, n)
            jacobian_at = lambda x: self.raw_features_and_jacobian(x)[1][0]  # noqa: E731
            hessians = torch.autograd.functional.jacobian(jacobian_at, zero)[:, :, 0]
            curvature = hessians.reshape(self.n_features, -1).T  # (n^2, N)
            target = (torch.eye(self.n_inputs, dtype=zero.dtype) + 1.0).reshape(-1)
            gains = torch.linalg.pinv(curvature) @ target  # the least-norm gains
            if (curvature @ gains - target).abs().max() > torch.finfo(zero.dtype).eps ** 0.5 * target.abs().max():
                need = self.n_inputs * (self.n_inputs + 1) // 2
                raise ConfigError(key, f"features whose curvatures at the goal span the symmetric {self.n_inputs} x "
                                  f"{self.n_inputs} matrices (at least {need} distinct ones; a mirrored pair gives "
                                  "one), or false", f"{self.n_features} features")
        self.register_buffer("gains", gains)

    def forward(self, xbar: torch.Tensor) -> torch.Tensor:
        return self.features_and_jacobian(xbar)[0]

    def jacobian(self, xbar: torch.Tensor) -> torch.Tensor:
        return self._centred_jacobian(self.raw_features_and_jacobian(xbar)[1])  # phi's centring not paid

    def features_and_jacobian(self, xbar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        phi, jac = self.raw_features_and_jacobian(xbar)
        phi = phi - self.phi0 - xbar @ self.jac0.T
        return phi * self.gains, self._centred_jacobian(jac)

    def _centred_jacobian(self, raw: torch.Tensor) -> torch.Tensor:
        return (raw - self.jac0) * self.gains[:, None]
