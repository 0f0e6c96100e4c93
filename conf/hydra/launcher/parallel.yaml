# hydra/launcher=parallel: a sweep's jobs in parallel on this machine, the parent process one of them.
#
#   python -m pipelines.synthesize -m hydra/launcher=parallel seed=0,1,2,3
#
# n_jobs jobs at once: one in the parent process (which has imported the pipeline already) and
# n_jobs - 1 in worker processes forked from it as its first job starts, warm at once
# (hydra_plugins/ndf2hf_launcher/forked_workers.py); start=spawn: fresh loky workers that import
# the pipeline beside the parent's start-up (pipelines/warm_workers.py). Jobs go one at a time to
# whichever is free. Each job is its own MLflow run; the parent process creates the store
# and the sweep's parent run before any job starts (pipelines/tracking.py), so a brand-new local
# sqlite store is safe. A worker takes jobs only once the machine has half a core idle
# (join=idle; hydra_plugins/ndf2hf_launcher/idle_cores.py): a serial sweep of short jobs already
# keeps two cores busy, its figures drawn beside it, and a worker would only add its own start.
# On a bigger machine: hydra.launcher.n_jobs=8, or -1 for every core.
# Threads per job: each job may use cores // n_jobs threads (FFTs, ray casting, parallel chains,
# Mitsuba; ndf2hf.threads), so two jobs on two cores run two threads, not four; `threads=N`
# overrides it. With chains=N, use n_jobs * N <= cores. Hydra's own joblib launcher (every job in
# a worker, joblib's options) stays available as hydra/launcher=joblib.
defaults:
  - parallel_schema   # the options' types (ParallelLauncherConf)
  - _self_

n_jobs: 2           # concurrent jobs, the parent's included; -1 = all cores
verbose: 0          # > 0: a line as each job ends
start: fork         # workers forked from the parent as its first job starts (warm at once); spawn: fresh ones
join: idle          # a worker takes jobs once the machine has a core to spare; start: at once
