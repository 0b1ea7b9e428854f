from aac_torch.plants.base import DriftFreePlant
from aac_torch.plants.camera import PinholeCamera
from aac_torch.plants.ibvs import ImageBasedVisualServo
from aac_torch.plants.linear import LinearDriftFree
from aac_torch.plants.wmr import WheeledMobileRobot

__all__ = ["DriftFreePlant", "ImageBasedVisualServo", "LinearDriftFree", "PinholeCamera", "WheeledMobileRobot"]
