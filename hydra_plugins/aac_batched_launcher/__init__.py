"""aac_torch's Hydra launcher ``hydra/launcher=batched``: a sweep's jobs that differ only in numbers as one batched
integration (aac_torch/sweep_launch.py). Hydra imports every module here at start-up: they import nothing heavy."""
