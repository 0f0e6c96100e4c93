"""Imported by the ``parallel`` launcher's forkserver before it forks any worker
(:data:`pipelines.warm_workers.PRELOAD`): importing this module runs
:func:`pipelines.warm_workers.preload`, so every worker starts with the pipeline imported and
warm. Nothing else imports it (a forkserver can only be told module names)."""

from pipelines.warm_workers import preload

preload()
