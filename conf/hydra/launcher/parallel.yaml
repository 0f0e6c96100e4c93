# hydra/launcher=parallel: a sweep's jobs in parallel worker processes on this machine.
#
#   python -m pipelines.synthesize -m hydra/launcher=parallel seed=0,1,2,3
#
# Hydra's joblib launcher (plugin hydra-joblib-launcher, a core dependency) with one worker per
# core of the 2-core reference machine. On a bigger machine: hydra.launcher.n_jobs=8, or -1 for
# every core. Each job is a separate process with its own MLflow run; the parent process creates
# the store and the sweep's parent run before any worker starts (pipelines/tracking.py), so a
# brand-new local sqlite store is safe. Threads per job: each job may use cores // n_jobs threads
# (FFTs, ray casting, parallel chains, Mitsuba; ndf2hf.threads), so two jobs on two cores run two
# threads, not four; `threads=N` overrides it. With chains=N, use n_jobs * N <= cores.
# Every key of the plugin's `joblib` config can be overridden: hydra.launcher.<key>=...
defaults:
  - joblib          # the plugin's config in this group (hydra_plugins.hydra_joblib_launcher)
  - _self_

n_jobs: 2           # concurrent jobs (worker processes); -1 = all cores
prefer: processes   # processes, not threads: each job imports and runs independently
verbose: 0          # > 0: joblib prints a line as jobs are dispatched and complete
