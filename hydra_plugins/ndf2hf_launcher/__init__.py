"""ndf2hf's Hydra launcher: ``hydra/launcher=parallel``, a sweep's jobs on this machine's cores with
the parent process running jobs too (``parallel_launcher.py``). Hydra instantiates only plugins
defined under the ``hydra_plugins`` namespace package."""
