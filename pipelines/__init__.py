"""Experiment pipelines around the :mod:`ndf2hf` core: Hydra configs, MLflow tracking, plots, reports.

- :mod:`pipelines.config`: the structured config schemas (registered in Hydra's ConfigStore).
- :mod:`pipelines.jobs`: turning a config into validated core objects; sweep pre-validation.
- :mod:`pipelines.synthesize`: ``python -m pipelines.synthesize``, one MLflow run per Hydra job.
- :mod:`pipelines.report`: ``python -m pipelines.report``, an HTML/Markdown report of runs.
- :mod:`pipelines.tracking`: everything that talks to MLflow (the only module importing it).
- :mod:`pipelines.plotting`: every figure (matplotlib, Agg backend).

The core (:mod:`ndf2hf`) knows nothing of Hydra, MLflow or plotting.
"""
