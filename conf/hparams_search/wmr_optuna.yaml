# @package _global_
# A TPE search of the WMR gains (conf/experiment/wmr_paper.yaml) for the lowest objective, by default the cost J
# over the paper's 20 s: aac-run -m hparams_search=wmr_optuna    (trials in parallel: add hydra/launcher=joblib)
# Trial k runs in runs/multirun/<date_time>/k/; the best gains go to optimization_results.yaml beside them. Its
# figures are not drawn (output.figures: auto): aac-figures runs/multirun/<date_time>/k draws them from the folder.
# The ranges bracket the paper's gains by about 5x each way (the slowest corner runs 20 s in about 20 s); far
# stiffer gains (e.g. k_cl = 500 with gamma_theta = 0.1) make the adaptive solver crawl, so they are left out.
defaults:
  - override /hydra/sweeper: optuna

objective:
  metric: cost
  reduce: median

hydra:
  sweep:
    subdir: ${hydra.job.num}   # a trial's folder by its number: its gains in full make a name of ~200 characters
  hydra_logging:
    loggers:
      alembic:                 # optuna's database layer lists its plugins at import
        level: WARNING
  sweeper:
    direction: minimize
    study_name: wmr_gains
    storage: null    # in memory; sqlite:///wmr_gains.db keeps the study, and each rerun adds n_trials to it
    n_trials: 12
    n_jobs: 2        # trials asked per batch: the launcher runs them, in parallel with hydra/launcher=joblib
    sampler:
      seed: 0        # a reproducible search
      n_startup_trials: 4   # random trials before TPE models the results
    params:
      critic.gamma_c: tag(log, interval(2.0, 50.0))          # paper 10
      actor.gamma_a: tag(log, interval(0.003, 0.03))         # paper 0.01
      actor.gamma_a2: tag(log, interval(2.0, 50.0))          # paper 10.9
      estimator.k_cl: tag(log, interval(10.0, 200.0))        # paper 50
      estimator.gamma_theta: tag(log, interval(0.003, 0.03)) # paper 0.01
