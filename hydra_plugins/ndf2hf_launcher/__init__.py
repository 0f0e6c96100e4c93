"""ndf2hf's Hydra launcher: Hydra's joblib launcher on workers forked from a preloaded forkserver
(``forkserver_joblib.py``, the ``hydra/launcher=parallel`` preset). Hydra instantiates only
plugins defined under the ``hydra_plugins`` namespace package."""
