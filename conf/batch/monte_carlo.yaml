# Monte Carlo: B runs with initial states drawn around x0 and true parameters drawn from the experiment's
# theta_range, integrated as one batched system. aac-run experiment=wmr_paper batch=monte_carlo batch.size=256
defaults:
  - single
  - _self_

size: 256
nominal_first: false
spread: 0.05       # the WMR law turns its value estimate indefinite for some starts beyond about 0.1 (docs/experiments.md)
theta: ${theta_range}
