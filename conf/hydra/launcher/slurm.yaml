# hydra/launcher=slurm: each job of a sweep as one task of a Slurm job array (via submitit).
#
#   python -m pipelines.synthesize -m hydra/launcher=slurm hydra.launcher.partition=cpu \
#          strategy=basic,theta,phi seed='range(10)'
#
# Plugin: hydra-submitit-launcher (in the `dev` extra). Run it on a Slurm login node; Hydra blocks
# until every array task is done, then the sweep's parent run is closed. The tasks run this same
# Python environment and project checkout, so both must be on a filesystem the compute nodes share.
# The MLflow store must be reachable from the nodes too: a tracking server
# (mlflow.tracking_uri=http://HOST:5000, see scripts/tracking_server.sh) is the safe choice; a
# sqlite file works only on a shared filesystem with working locks (not most NFS setups).
# `hydra/launcher=submitit_local` runs the same code path on this machine, without Slurm.
# Every key of the plugin's `submitit_slurm` config can be overridden: hydra.launcher.<key>=...
defaults:
  - submitit_slurm  # the plugin's config in this group (hydra_plugins.hydra_submitit_launcher)
  - _self_

partition: null             # sbatch --partition; null = the cluster's default partition
account: null               # sbatch --account, if your site charges jobs to an account
qos: null                   # sbatch --qos
timeout_min: 60             # wall-time limit per job (minutes); a 1024x1024 anisotropic projection
                            #   run takes about 40 s here; raise it with a long time_budget_s
cpus_per_task: 1            # cores per job, and the threads it may use (ndf2hf.threads); `chains=N`: give it N
mem_gb: 2                   # memory per job; that 1024x1024 run peaks at about 0.7 GB
nodes: 1
tasks_per_node: 1           # one Hydra job per array task
array_parallelism: 64       # at most this many tasks of the array run at once
signal_delay_s: 120         # Slurm sends USR1 this long before the time limit
max_num_timeout: 0          # no automatic resubmission after a timeout
submitit_folder: ${hydra.sweep.dir}/.submitit/%j   # sbatch scripts, pickles and per-task logs
setup: null                 # shell lines run before the task, e.g. ["module load python/3.11"]
additional_parameters: {}   # other sbatch options, e.g. {mail-type: END, mail-user: me@example.org}
