"""The console scripts: each runs its module's ``main`` through :func:`pipelines.cli.run_and_exit`
(no second of interpreter teardown after the work is recorded), as ``python -m pipelines.<name>``
does. Tests call the modules' ``main`` functions directly."""

from __future__ import annotations

import sys

from .cli import run_and_exit


def synthesize() -> None:
    from .startup import start_early

    start_early(sys.argv[1:])
    from pipelines.synthesize import main  # by the package name: joblib pickles the task by reference

    run_and_exit(main)


def report() -> None:
    from pipelines.report import main

    run_and_exit(main)


def tune() -> None:
    from pipelines.tune import main

    run_and_exit(main)


def ambiguity() -> None:
    from pipelines.ambiguity import main

    run_and_exit(main)
