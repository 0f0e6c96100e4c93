"""Run an entry point's ``main()`` in-process with a command line, for the tests of its checks.

The checks (:func:`pipelines.cli.guard`) run before Hydra, so a bad command line never reaches
Hydra and the call ends in ``SystemExit``; this is the same code path as the console script,
without a new interpreter per case. Tests of the command line as a process stay subprocess tests.
"""

from __future__ import annotations

import importlib
import sys


def run_main(monkeypatch, capsys, module: str, *argv: str) -> tuple[int, str]:
    """``(exit status, stderr)`` of ``module.main()`` with ``argv``; the call must exit."""
    mod = importlib.import_module(module)
    monkeypatch.setattr(sys, "argv", [module, *argv])
    capsys.readouterr()
    try:
        mod.main()
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    else:
        raise AssertionError(f"{module}.main() {' '.join(argv)} did not exit")
    return code, capsys.readouterr().err.strip()
