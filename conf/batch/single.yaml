# One run by default; `batch.size=B` adds B - 1 runs that start in a box around x0 and share the plant's theta.
# For Monte Carlo over initial states and true parameters, pick `batch=monte_carlo`.
defaults:
  - /schema/batch/single@_here_   # keys and types: aac_torch/config_schema.py
  - _self_

size: 1            # B runs integrated as one system
seed: ${seed}      # seeds the draws below
nominal_first: true    # run 0 keeps x0 and the plant's theta; the others are drawn
x0: box            # box: x0 + spread * U(-1, 1) per component; normal: x0 + spread * N(0, 1)
spread: 0.1        # half-width (box) or standard deviation (normal): a number, or a list of n
theta: null        # per-component [low, high] of the true parameters, drawn uniformly; null keeps the plant's
success:           # metrics.json's summary counts a run as a success when its metric is below the tolerance
  metric: final_state_error   # or error_ratio (image-based experiments)
  tolerance: 0.1    # e.g. 10 cm of the WMR, which starts 2.8 m away (its Brockett rest curve: README)
