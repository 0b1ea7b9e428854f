from aac_torch.bases.base import Basis
from aac_torch.bases.polynomial import PolynomialBasis

__all__ = ["Basis", "PolynomialBasis"]
