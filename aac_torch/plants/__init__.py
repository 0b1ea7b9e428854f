from aac_torch.plants.base import DriftFreePlant
from aac_torch.plants.wmr import WheeledMobileRobot

__all__ = ["DriftFreePlant", "WheeledMobileRobot"]
