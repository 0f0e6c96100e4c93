# hydra/launcher=ray_cluster: a sweep's jobs as Ray tasks on an EXISTING Ray cluster.
#
#   ray start --head --node-ip-address=127.0.0.1 --port=6379 --num-cpus=2 --include-dashboard=false
#   python -m pipelines.synthesize -m hydra/launcher=ray_cluster hydra.launcher.ray.init.address=127.0.0.1:6379 \
#          mlflow.tracking_uri=http://127.0.0.1:5000 seed=0,1,2,3
#
# The address: hydra.launcher.ray.init.address=HOST:PORT, else $RAY_ADDRESS, else "auto" (the cluster this
# machine belongs to). Needs the ray extra (pip install -e '.[ray]', cloudpickle<3: a separate venv is best),
# this project installed on every node, and an MLflow store the nodes reach (a tracking server, e.g.
# scripts/local_cluster.sh or scripts/tracking_server.sh). Ray's workers inherit the environment of
# `ray start` (PYTHONPATH, NO_PROXY, ...), not of the submitting shell.
# Every key is passed on: ray.init.* to ray.init(), ray.remote.* to ray.remote() of each job.
defaults:
  - ray             # the plugin's config in this group (hydra_plugins.hydra_ray_launcher)
  - _self_

ray:
  init:
    address: ${oc.env:RAY_ADDRESS,auto}   # the cluster to join; never starts a private one
    object_store_memory: null # set by the cluster, not here (the plugin's 75 MB default is refused
                              #   when joining an existing cluster)
  remote:
    num_cpus: 1               # cores reserved per job
