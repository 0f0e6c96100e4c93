"""The command line before Hydra: every bad command line is one line on stderr and exit status 2.

:func:`guard` runs in the ``main()`` of every entry point, before ``@hydra.main`` gets control. It
parses the overrides, expands a ``-m`` sweep into its jobs, composes each job's config with
Hydra's own compose API and runs the entry point's ``check`` on it (``OmegaConf.to_object`` with
every range check, the target file, ...). Any problem, Hydra's own composition errors included,
becomes one line naming the key, file or option and what is allowed:

- an unknown key, with a "did you mean" (``itertions=100``);
- ``+key=value`` for a key that is not in the schema (Hydra would append it silently); ``+`` stays
  allowed for ``hydra.*`` keys and inside free-form mappings such as ``target.generator_options``;
- a wrong type (``resolution=abc``);
- an unknown group option, listing the choices (``strategy=annealing``, ``experiment=paper_foo``);
- override grammar errors.

Then the tracking store is checked (:func:`pipelines.tracking.check_store`), so an unreachable server
or an unwritable store or artifact folder also fails here, in seconds, before any run starts.
"""

from __future__ import annotations

import difflib
import sys
from typing import TYPE_CHECKING, Callable, Iterable

from .paths import CONF_DIR

if TYPE_CHECKING:  # OmegaConf is imported where it is used: a process starting up imports this module first
    from omegaconf import DictConfig

EXIT_USAGE = 2
#: A run or sweep interrupted by Ctrl-C or SIGTERM (128 + SIGINT), its best so far recorded.
EXIT_INTERRUPTED = 130

#: Flags after which Hydra prints something instead of running: leave those to Hydra.
_INFO_FLAGS = ("-h", "--help", "--hydra-help", "-i", "--info", "-c", "--cfg", "--shell-completion",
               "-sc", "--version", "-p", "--package", "--resolve")
_VALUE_FLAGS = ("-cp", "--config-path", "-cn", "--config-name", "-cd", "--config-dir",
                "--experimental-rerun")


class UsageError(ValueError):
    """A bad command line: the message is one line."""


def one_line(msg) -> str:
    return " ".join(str(msg).split())


def launcher_choice(overrides: list[str], default: str | None = None) -> str | None:
    """The ``hydra/launcher=`` choice among a command line's overrides, else ``default``."""
    return next((o.split("=", 1)[1] for o in overrides if o.startswith("hydra/launcher=")), default)


def split_argv(argv: Iterable[str]) -> tuple[bool, list[str], bool]:
    """``(multirun, overrides, leave_to_hydra)`` of a command line."""
    multirun, overrides, leave = False, [], False
    it = iter(argv)
    for a in it:
        if a in ("-m", "--multirun"):
            multirun = True
        elif a in _INFO_FLAGS or a.split("=", 1)[0] in _INFO_FLAGS:
            leave = True
        elif a in _VALUE_FLAGS:
            leave = True  # another config: Hydra's business
            next(it, None)
        elif a.startswith("-"):
            leave = True
        else:
            overrides.append(a)
    return multirun, overrides, leave


def _flat_keys(cfg, prefix: str = "") -> list[str]:
    from omegaconf import DictConfig

    out = []
    if isinstance(cfg, DictConfig):
        for k in cfg.keys():
            key = f"{prefix}{k}"
            out.append(key)
            try:
                v = cfg._get_node(k)
            except Exception:  # noqa: BLE001
                continue
            if isinstance(v, DictConfig):
                out.extend(_flat_keys(v, key + "."))
    return out


def _did_you_mean(key: str, candidates: list[str]) -> str:
    m = difflib.get_close_matches(key, candidates, n=1, cutoff=0.6)
    return f"; did you mean {m[0]!r}?" if m else ""


def _free_form(cfg: DictConfig, key: str) -> bool:
    """Whether ``key`` lies inside a free-form mapping of the schema (a ``Dict[str, Any]`` field)."""
    from omegaconf import DictConfig, OmegaConf

    parts = key.split(".")
    node = cfg
    for p in parts[:-1]:
        if not isinstance(node, DictConfig) or p not in node:
            return False
        node = node._get_node(p)
        if isinstance(node, DictConfig) and OmegaConf.get_type(node) is dict:
            return True
    return False


def _describe_compose_error(e: Exception, base: DictConfig | None) -> str:
    from hydra.errors import MissingConfigException
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError, ValidationError

    if isinstance(e, MissingConfigException):
        missing = str(e).split("Could not find '", 1)[-1].split("'", 1)[0]
        group, _, option = missing.rpartition("/")
        choices = ", ".join(getattr(e, "options", None) or [])
        if group:
            return f"{group}={option}: no such option; choose one of: {choices}"
        return one_line(str(e).splitlines()[0])
    cause = e.__cause__ or e
    key = getattr(cause, "full_key", None)
    if isinstance(cause, (ConfigAttributeError, ConfigKeyError)) and key:
        cands = _flat_keys(base) if base is not None else []
        return f"unknown key {key!r}{_did_you_mean(key, cands)} (see pipelines/config.py for every key)"
    if isinstance(cause, ValidationError) and key:
        msg = (getattr(cause, "msg", None) or str(cause)).splitlines()[0]
        return f"{key}: {msg}"
    first = (str(e).splitlines() or [type(e).__name__])[0]
    detail = (str(cause).splitlines() or [""])[0] if cause is not e else ""
    return one_line(f"{first}{': ' + detail if detail and detail not in first else ''}")


def _job_overrides(overrides: list[str], multirun: bool) -> list[list[str]]:
    """Every job's overrides: one job, or the basic sweeper's expansion of a ``-m`` sweep."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    parser = OverridesParser.create()
    for o in overrides:
        try:
            parser.parse_overrides([o])
        except HydraException as e:
            raise UsageError(f"{o}: " + one_line(str(e).splitlines()[0]) + " (override syntax: key=value, "
                             "lists as key=[a,b]; quote items holding '=', ',' or spaces, e.g. "
                             "common=['target=ggx','resolution=64'])") from None
    parsed = parser.parse_overrides(overrides)
    if not multirun:
        sweeps = [o.input_line for o in parsed if o.is_sweep_override()]
        if sweeps:
            raise UsageError(f"{sweeps[0]}: a sweep needs -m (python -m ... -m {sweeps[0]})")
        return [list(overrides)]
    if any(o.key_or_group.startswith("hydra.sweeper") or o.key_or_group == "hydra/sweeper" for o in parsed):
        return [[]]  # another sweeper chooses its jobs: check the config it starts from
    return expand_sweep(parsed)


def expand_sweep(overrides) -> list[list[str]]:
    """The jobs of a basic-sweeper multirun: one override list per job (``overrides``: strings,
    or already parsed overrides)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = [o for o in overrides if not isinstance(o, str)]
    if len(parsed) != len(overrides):
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    return [list(job) for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]


def _varying(jobs: list[list[str]]) -> set[str]:
    """Keys whose value differs between the jobs of a sweep."""
    values: dict[str, set[str]] = {}
    for job in jobs:
        for o in job:
            k, _, v = o.partition("=")
            values.setdefault(k, set()).add(v)
    return {k for k, v in values.items() if len(v) > 1 or any(k not in dict(o.split("=", 1) for o in j if "=" in o)
                                                               for j in jobs)}


def compose_checked(config_name: str, overrides: list[str]) -> DictConfig:
    """Compose one job's config; errors as :class:`UsageError` (one line)."""
    from hydra import compose
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    parsed = OverridesParser.create().parse_overrides(overrides)
    try:
        cfg = compose(config_name=config_name, overrides=overrides)
    except Exception as e:  # noqa: BLE001 - Hydra raises several kinds
        try:
            base = compose(config_name=config_name,
                           overrides=[o.input_line for o in parsed if _is_group(o.key_or_group)])
        except Exception:  # noqa: BLE001
            base = None
        raise UsageError(_describe_compose_error(e, base)) from None
    adds = [o for o in parsed if o.is_add() or o.is_force_add()]
    if adds:
        base = compose(config_name=config_name, overrides=[o.input_line for o in parsed if o not in adds])
        for o in adds:
            key = o.key_or_group
            if key.startswith("hydra.") or key.startswith("hydra/") or _is_group(key):
                continue
            if OmegaConf.select(base, key, default="__missing__") != "__missing__":
                continue  # ++key on an existing key: a plain override
            if _free_form(base, key):
                continue
            raise UsageError(f"{o.input_line}: {key!r} is not a config key{_did_you_mean(key, _flat_keys(base))}"
                             " (+key=value only adds keys inside free-form mappings such as "
                             "target.generator_options, or hydra.*)")
    return cfg


class _JobComposer:
    """:func:`compose_checked` for the jobs of a sweep, composing once per set of structural
    overrides (config groups, ``+``/``~``, ``hydra.*``): a job's plain ``key=value`` overrides are
    then applied to a copy of that composition exactly as Hydra applies them after composing
    (``ConfigLoaderImpl._apply_overrides_to_config``). A sweep of 1000 seeds is one composition,
    not 1000 (each about 0.1 s). Should the short way fail, the job is composed whole, so its
    error reads as Hydra's own."""

    def __init__(self, config_name: str):
        from hydra.core.override_parser.overrides_parser import OverridesParser

        self.config_name = config_name
        self.parser = OverridesParser.create()
        self.bases: dict[tuple[str, ...], DictConfig] = {}
        #: the task overrides (``hydra.*`` left out) of every job composed so far
        self.task_overrides: set[tuple[str, ...]] = set()

    def __call__(self, job: list[str]) -> DictConfig:
        import copy

        from hydra._internal.config_loader_impl import ConfigLoaderImpl

        parsed = self.parser.parse_overrides(job)
        self.task_overrides.add(tuple(o.input_line for o in parsed if not o.is_hydra_override()))
        values = [o for o in parsed if is_plain_value(o)]
        key = tuple(o.input_line for o in parsed if not is_plain_value(o))
        if key not in self.bases:
            self.bases[key] = compose_checked(self.config_name, list(key))
        cfg = copy.deepcopy(self.bases[key])
        try:
            ConfigLoaderImpl._apply_overrides_to_config(values, cfg)
        except Exception:  # noqa: BLE001 - Hydra's words for it: compose the job whole
            return compose_checked(self.config_name, job)
        return cfg


#: Per process and config name: the task overrides of the jobs :func:`guard` composed and checked.
_CHECKED_JOBS: dict[str, set[tuple[str, ...]]] = {}


def checked_jobs(config_name: str, batch) -> bool:
    """Whether :func:`guard` composed and checked every job of ``batch`` (task override lists, as
    Hydra's sweeper makes them) in this process: then composing them again only to validate the
    batch (Hydra's ``Sweeper.validate_batch_is_legal``) finds nothing new."""
    done = _CHECKED_JOBS.get(config_name)
    return done is not None and all(tuple(job) in done for job in batch)


def is_plain_value(o) -> bool:
    """A parsed override that sets one config value (``key=value``: no config group, ``hydra.*``,
    ``+``/``++``/``~`` or sweep), which Hydra applies after composing: a composition without it
    can be reused (:class:`_JobComposer`, the ``cached`` sweeper)."""
    k = o.key_or_group
    return (not (o.is_add() or o.is_force_add() or o.is_delete() or o.is_sweep_override())
            and o.package is None and not o.is_hydra_override() and not k.startswith("hydra") and not _is_group(k))


def _is_group(key: str) -> bool:
    return key.split("@", 1)[0].split("/", 1)[0] in _groups()


_GROUPS: set[str] | None = None


def _groups() -> set[str]:
    global _GROUPS
    if _GROUPS is None:
        _GROUPS = {p.name for p in CONF_DIR.iterdir() if p.is_dir()} | {"hydra"}
    return _GROUPS


def guard(config_name: str, prog: str, check: Callable[[DictConfig], object] | None = None,
          argv: list[str] | None = None, *, store: Callable[[list[DictConfig]], None] | None = None) -> None:
    """Validate the command line (see the module docstring); on a problem write
    ``<prog>: error: <one line>`` to stderr and exit 2. ``check(cfg)`` validates one composed job
    config and raises ``ValueError`` (one line); ``store(cfgs)`` checks where the runs will go."""
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    argv = sys.argv[1:] if argv is None else argv
    multirun, overrides, leave = split_argv(argv)
    if leave:
        return
    try:
        jobs = _job_overrides(overrides, multirun)
        cfgs = []
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            seen = set()
            varying = _varying(jobs)
            compose_job = _JobComposer(config_name)
            for num, job in enumerate(jobs):
                if tuple(job) in seen:
                    continue
                seen.add(tuple(job))
                shown = " ".join(o for o in job if o.split("=", 1)[0] in varying) or "no overrides"
                where = f"sweep job #{num} ({shown}): " if len(jobs) > 1 else ""
                try:
                    cfg = compose_job(job)
                    if check is not None:
                        check(cfg)
                except (UsageError, ValueError) as e:
                    raise UsageError(where + one_line(e)) from None
                cfgs.append(cfg)
        GlobalHydra.instance().clear()
        if store is not None and cfgs:
            store(cfgs)
        _CHECKED_JOBS[config_name] = compose_job.task_overrides
    except (UsageError, ValueError) as e:
        sys.stderr.write(f"{prog}: error: {one_line(e)}\n")
        sys.stderr.flush()
        sys.exit(EXIT_USAGE)


_GC_HELD = False


def hold_gc() -> None:
    """Hold Python's cyclic garbage collector while a process starts up, until :func:`release_gc`.

    Importing MLflow, SQLAlchemy, Hydra, numba and matplotlib creates about two million objects,
    and Python 3.11 walks all of them in each full collection it triggers on the way: 7 such passes,
    1.0 CPU-s, in one 8x8 run of about 5 s (measured with ``gc.callbacks``). Objects made while
    starting up live as long as the process, so nothing is lost by not collecting them. Released
    when a sweep begins (its tracking callback, whatever the sweeper and launcher) or a job's task begins, in
    the figure drawer once matplotlib is in, and in a warm worker once warm."""
    import gc

    global _GC_HELD
    if gc.isenabled():
        gc.disable()
        _GC_HELD = True


def release_gc() -> None:
    """End :func:`hold_gc`: what exists now moves to the collector's permanent generation
    (``gc.freeze``: later collections skip it), and collection resumes. Nothing if not held."""
    import gc

    global _GC_HELD
    if _GC_HELD:
        _GC_HELD = False
        gc.freeze()
        gc.enable()


def run_and_exit(main: Callable[[], object]) -> None:
    """Run a console entry point, then leave without Python's interpreter teardown.

    With MLflow, SQLAlchemy, pandas and numba loaded, the teardown spends about 1 s freeing
    objects that the operating system frees anyway, after everything has been recorded. Only the
    teardown is skipped: non-daemon threads are joined (``threading._shutdown``, which also drains
    thread pools), atexit handlers run (logging, MLflow, joblib's workers), the standard streams
    are flushed, and the process exits with ``main``'s status. An exception other than
    ``SystemExit`` takes the ordinary way out (traceback, teardown), and so does a run under a
    profiler or a tracer (``python -m cProfile`` writes its file after ``main`` returns).
    """
    import atexit
    import threading

    if sys.getprofile() is not None or sys.gettrace() is not None:
        main()
        return
    try:
        main()
        code = 0
    except SystemExit as e:
        if e.code is None or isinstance(e.code, int):
            code = e.code or 0
        else:
            print(e.code, file=sys.stderr)
            code = 1
    shutdown = getattr(threading, "_shutdown", None)
    if shutdown is not None:
        shutdown()
    atexit._run_exitfuncs()
    exit_now(code)


def exit_now(code: int) -> None:
    """Flush the standard streams and end the process at once (``os._exit``): no atexit handler,
    no interpreter teardown. For the very end of a process whose work is recorded."""
    import os

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(code)
