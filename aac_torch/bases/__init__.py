from aac_torch.bases.base import Basis, CentredBasis
from aac_torch.bases.mlp import MLPBasis
from aac_torch.bases.polynomial import PolynomialBasis
from aac_torch.bases.rbf import RBFBasis

__all__ = ["Basis", "CentredBasis", "MLPBasis", "PolynomialBasis", "RBFBasis"]
