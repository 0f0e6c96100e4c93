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
  - override hydra/sweeper: cached   # Hydra's basic sweeper, composing jobs the short way (hydra_plugins/ndf2hf_sweeper/)

resolution: 8               # points per side of the synthesised heightfield
iterations: 1000            # moves
step_size: 0.5              # maximum height change of one move
seed: 0
boundary: open              # open | periodic
dx: null                    # grid spacing along x (null: a measured target's own, else 1)
dy: null                    # along y (null: a measured target's own, else dx)
tolerance: 0.0              # stop early once the MSE is at most this (0: only on an exact match)
time_budget_s: null         # stop after about this many seconds (null: no limit)
ndf:
  theta_bins: 9             # loss bins over theta_m in [0, theta_max] deg
  theta_max: 90.0           # steeper facets count in the last bin (real surfaces: a few degrees)
  phi_bins: 1               # loss bins over phi_m in [0, 360) deg
  heldout_factor: 4         # held-out metrics use bins this many times finer
mlflow:
  tracking_uri: null        # null = sqlite:///<project root>/mlflow.db
  experiment: ndf2hf
progress: true              # a throttled one-line progress on stderr
record_points: 2000         # points of the logged curves
checkpoint_every_s: 60      # log a resumable checkpoint (checkpoint.npz) this often (null: only at a stop)
resume: null                # an MLflow run id: continue that run's checkpoint (same overrides) to the same result
relaunch: skip_finished     # in a sweep: skip jobs FINISHED before with the same config_hash, resume FAILED/KILLED
                            # ones from their checkpoints (rerun: run every job again)
threads: null               # threads one job may use (FFTs, ray casting, chains, Mitsuba); null: all cores,
                            # or in a sweep the launcher's cores per job (parallel: cores / n_jobs)
debug:
  fail_at_iteration: null   # testing hook: raise once this many moves are made
analysis:                   # measured on every result besides its NDF
  masking: true             # ray-cast masking vs the target's Smith G1 (periodic runs): g1_rmse, masking.png/.csv
  masking_theta_step: 5.0   # incidences 0..85 deg in these steps
  masking_phi: [0.0, 45.0, 90.0]
  masking_samples: null     # ray-cast points (null: ndf2hf.masking's default)
  render: auto              # Mitsuba 3 appearance (pip install -e .[render]): auto | on | off
  render_spp: 16            # 16 or 64: Mitsuba's low-discrepancy sampler
  render_pixels: 64
  mesh: ply                 # heightfield mesh artifact: ply | obj | none
  mesh_max_points: 262144   # no mesh file above this many points (512^2; heightfield.npy determines it)
  g2: true                  # joint masking-shadowing G2 from the same cast (g2.csv, g2.png)

hydra:
  job:
    chdir: false
  callbacks:
    tracking:               # creates the MLflow store and a parent run per sweep
      _target_: pipelines.sweep_callback.TrackingCallback
