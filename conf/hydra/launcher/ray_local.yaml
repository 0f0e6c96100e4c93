# hydra/launcher=ray_local: a sweep's jobs as Ray tasks on a local Ray cluster (started for the sweep).
#
#   pip install -e '.[ray]'     # hydra-ray-launcher; it needs cloudpickle<3, so keep it out of
#                               # environments that need cloudpickle>=3 (a separate venv is best)
#   python -m pipelines.synthesize -m hydra/launcher=ray_local seed=0,1,2,3
#
# Composes only when hydra-ray-launcher is installed: it extends the plugin's `ray` config. This
# file cannot itself be called ray.yaml: a file of that name in conf/ would shadow the plugin's
# config, and Hydra would then find this file when looking for its parent.
# To use an existing cluster instead (this project installed on its nodes, the MLflow store reachable
# from them, e.g. a tracking server: scripts/tracking_server.sh), use the preset
#   hydra/launcher=ray_cluster hydra.launcher.ray.init.address=HOST:PORT
# Every key is passed on: ray.init.* to ray.init(), ray.remote.* to ray.remote() of each job.
defaults:
  - ray             # the plugin's config in this group (hydra_plugins.hydra_ray_launcher)
  - _self_

ray:
  init:
    address: null             # null: start a private local cluster for this sweep
    _node_ip_address: 127.0.0.1  # the local cluster's own services on loopback only
    num_cpus: 2               # cores the local cluster may use (both cores of the reference machine)
    include_dashboard: false  # no dashboard web server
    dashboard_host: 127.0.0.1 # if you switch the dashboard on: loopback only
  remote:
    num_cpus: 1               # cores reserved per job: at most num_cpus jobs run at once
