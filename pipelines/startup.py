"""What a synthesis command starts first thing, before it imports the core (its console script
``ndf2hf-synthesize`` and ``python -m pipelines.synthesize`` alike)."""

from __future__ import annotations

import logging

logger = logging.getLogger(__name__)


def start_early(argv: list[str]) -> None:
    """First thing in a synthesis command (``ndf2hf-synthesize``, ``python -m
    pipelines.synthesize``), before it imports the core: Python's collector held until the sweep
    or the task begins (:func:`pipelines.cli.hold_gc`); the store service started when the
    command line records to a sqlite store (:mod:`pipelines.store_service`: MLflow is imported
    there, on the second core, from now on); a parallel sweep's loky workers started
    (:func:`pipelines.warm_workers.start_early`)."""
    from .cli import hold_gc, split_argv

    hold_gc()
    from . import store_service
    from .tracking import command_line_store

    _, overrides, leave = split_argv(argv)
    uri = None if leave else command_line_store(overrides)  # leave: --help, --cfg, ...: nothing recorded
    if uri is not None and store_service.served(uri):
        try:
            store_service.start()
        except OSError as e:  # only speed depends on it
            logger.debug("store service not started: %s", e)
    from .warm_workers import start_early as start_workers

    start_workers(argv)
