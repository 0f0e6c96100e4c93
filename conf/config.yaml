# python -m pipelines.synthesize [overrides]     (one MLflow run per Hydra job; -m sweeps)
# Schema and allowed ranges: pipelines/config.py (SynthesizeConfig). Examples:
#   python -m pipelines.synthesize experiment=paper_final seed=3
#   python -m pipelines.synthesize -m strategy=basic,theta,phi seed=0,1,2
#   python -m pipelines.synthesize -m hydra/launcher=joblib hydra.launcher.n_jobs=2 seed=0,1,2,3
defaults:
  - synthesize_schema
  - strategy: basic
  - schedule: geometric
  - target: heightfield
  - _self_
  - experiment: null        # a preset from conf/experiment/, applied over this file

resolution: 8               # points per side of the synthesised heightfield
iterations: 1000            # moves
step_size: 0.5              # maximum height change of one move
seed: 0
boundary: open              # open | periodic
dx: 1.0                     # grid spacing
tolerance: 0.0              # stop early once the MSE is at most this (0: only on an exact match)
time_budget_s: null         # stop after about this many seconds (null: no limit)
ndf:
  theta_bins: 9             # loss bins over theta_m in [0, 90] deg
  phi_bins: 1               # loss bins over phi_m in [0, 360) deg
  heldout_factor: 4         # held-out metrics use bins this many times finer
mlflow:
  tracking_uri: null        # null = sqlite:///<project root>/mlflow.db
  experiment: ndf2hf
progress: true              # a throttled one-line progress on stderr
record_points: 2000         # points of the logged curves
checkpoint_every_s: 60      # log a resumable checkpoint (checkpoint.npz) this often (null: only at a stop)
resume: null                # an MLflow run id: continue that run's checkpoint (same overrides) to the same result
debug:
  fail_at_iteration: null   # testing hook: raise once this many moves are made

hydra:
  job:
    chdir: false
  callbacks:
    validate_sweep:         # checks every job of a sweep before any starts
      _target_: pipelines.jobs.SweepValidationCallback
    tracking:               # creates the MLflow store and a parent run per sweep
      _target_: pipelines.tracking.TrackingCallback
