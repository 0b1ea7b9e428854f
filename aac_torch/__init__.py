"""aac_torch: adaptive actor-critic optimal regulation of drift-free uncertain nonlinear systems."""
