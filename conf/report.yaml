# python -m pipelines.report mlflow.tracking_uri=URI mlflow.experiment=NAME report.out=DIR
# Writes DIR/report.html (self-contained) and DIR/report.md (+ PNGs) about the synthesis runs of the
# experiment, and logs them to MLflow as a run named "report". Schema: pipelines/config.py (ReportConfig).
defaults:
  - report_schema
  - _self_

mlflow:
  tracking_uri: null        # null = sqlite:///<project root>/mlflow.db
  experiment: ndf2hf
report:
  out: report               # output folder
  filter: ""                # an MLflow filter (AND only), quoted for Hydra, e.g.
                            #   "report.filter=\"params.strategy.name = 'phi'\""
  sweep_id: null            # only the runs of this sweep (tag sweep_id)
  threshold: 1.0            # MSE level for the time-to-threshold column
  max_curves: 200           # at most this many curves in the overlaid plots (best runs first)
  # report.verify=N re-runs N runs and compares them bit for bit; report.render=auto|on|off (and
  # report.render_pixels, report.render_spp, report.render_max) renders the best surfaces shown at
  # report time with Mitsuba 3: their defaults and checks are in pipelines/config.py (ReportOptions).

hydra:
  job:
    chdir: false
  run:
    dir: ${report.out}      # Hydra's .hydra/ and report.log go beside the report
