import pytest
import torch

from aac_torch.bases import PolynomialBasis
from aac_torch.errors import ConfigError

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
    with pytest.raises(ConfigError, match="basis.terms"):
        PolynomialBasis(3, terms=terms)


def test_bad_degrees_name_the_key():
    with pytest.raises(ConfigError, match="basis.degrees"):
        PolynomialBasis(3, degrees=[0])
