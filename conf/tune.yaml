# python -m pipelines.tune [synthesis overrides] [tune.* overrides]
# An Optuna study minimising best_mse over schedule, T0, gamma and step size. Every other key is the
# synthesis config (conf/config.yaml) that each trial starts from; trials are MLflow child runs of a
# parent run "tune <id>", which ends with the best trial's overrides and reproduce command.
# Example: python -m pipelines.tune experiment=paper_final tune.n_trials=40
defaults:
  - tune_schema
  - strategy: basic
  - schedule: geometric
  - target: heightfield
  - _self_
  - experiment: null

tune:
  n_trials: 30
  sampler_seed: 0
  seeds: [0, 1, 2]          # each trial's value is the mean best_mse over these seeds
  schedules: [geometric, logarithmic, linear, constant]
  t0: [0.001, 10000.0]      # log-uniform range of schedule.t0
  gamma: [0.99, 0.99999]    # range of schedule.gamma (geometric)
  step_size: [0.01, 1.0]    # log-uniform range of step_size

hydra:
  job:
    chdir: false
  run:
    dir: outputs/tune/${now:%Y-%m-%d_%H-%M-%S}
