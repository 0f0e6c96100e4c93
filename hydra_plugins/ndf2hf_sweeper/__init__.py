"""ndf2hf's Hydra plugin: the basic sweeper composing jobs the short way (``ndf2hf_sweeper.py``).
Hydra instantiates only plugins defined under the ``hydra_plugins`` namespace package."""
