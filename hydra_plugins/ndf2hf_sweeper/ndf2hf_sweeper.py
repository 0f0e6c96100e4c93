"""Hydra's basic sweeper, with each job's config composed the short way (``hydra/sweeper=cached``,
the default of ``pipelines.synthesize``). Hydra instantiates only plugins defined under the
``hydra_plugins`` namespace package, hence this room's place.

Hydra composes a sweep job's config from scratch (defaults tree, every YAML file, the schema) at
about 0.1-0.2 s a job, and does so twice in the parent (the sweeper checks that every job
composes, then the basic or joblib launcher composes it again; joblib's workers compose it a
third time). For a sweep of seeds and step sizes that is most of a job's cost. Here a job's
config is composed once per set of *structural* overrides (config groups such as
``strategy=theta``, ``hydra.*``), and a job's plain ``key=value`` overrides are applied to a copy
of that composition exactly as Hydra applies them after composing
(``ConfigLoaderImpl._apply_overrides_to_config``), with the per-job fields Hydra fills in
(``hydra.overrides.task``, ``hydra.job.override_dirname``) set as Hydra sets them. A job with an
added or deleted key (``+key``, ``++key``, ``~key``) is composed whole. The cache lives per
process (joblib's workers keep theirs from job to job). ``tests/test_sweeper.py`` checks that
the short way gives Hydra's config, field for field.
"""

from __future__ import annotations

import copy
from typing import Any

from hydra._internal.config_loader_impl import ConfigLoaderImpl, get_overrides_dirname
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.types import HydraContext
from omegaconf import DictConfig, OmegaConf, open_dict

#: Per process: (config name, master's hydra overrides, structural overrides) -> composed config.
_COMPOSED: dict[tuple, DictConfig] = {}
_MAX_COMPOSED = 64


class CachingConfigLoader(ConfigLoaderImpl):
    """Hydra's config loader whose :meth:`load_sweep_config` composes the short way (module
    docstring); everything else is Hydra's own."""

    @classmethod
    def wrap(cls, loader: ConfigLoaderImpl) -> "CachingConfigLoader":
        if isinstance(loader, cls):
            return loader
        new = cls.__new__(cls)
        new.__dict__.update(loader.__dict__)
        return new

    def load_sweep_config(self, master_config: DictConfig, sweep_overrides: list[str]) -> DictConfig:
        from pipelines.cli import is_plain_value

        parsed = OverridesParser.create().parse_overrides(list(sweep_overrides))
        if any(o.is_add() or o.is_force_add() or o.is_delete() or o.package is not None for o in parsed):
            return super().load_sweep_config(master_config, sweep_overrides)
        values = [o for o in parsed if is_plain_value(o)]
        structural = [o for o in parsed if not is_plain_value(o)]
        key = (str(master_config.hydra.job.config_name),
               tuple(OmegaConf.to_container(master_config.hydra.overrides.hydra)),
               tuple(o.input_line for o in structural))
        if key not in _COMPOSED:
            if len(_COMPOSED) >= _MAX_COMPOSED:
                _COMPOSED.clear()
            _COMPOSED[key] = super().load_sweep_config(master_config, [o.input_line for o in structural])
        cfg = copy.deepcopy(_COMPOSED[key])
        ConfigLoaderImpl._apply_overrides_to_config(values, cfg)
        app = [o for o in parsed if not o.is_hydra_override()]
        with open_dict(cfg.hydra):
            cfg.hydra.overrides.task = [o.input_line for o in app]
            cfg.hydra.job.override_dirname = get_overrides_dirname(
                overrides=app, kv_sep=cfg.hydra.job.config.override_dirname.kv_sep,
                item_sep=cfg.hydra.job.config.override_dirname.item_sep,
                exclude_keys=cfg.hydra.job.config.override_dirname.exclude_keys)
        OmegaConf.copy_cache(from_config=master_config, to_config=cfg)
        return cfg


class CachedBasicSweeper(BasicSweeper):
    """:class:`BasicSweeper` whose sweeper and launcher compose jobs through
    :class:`CachingConfigLoader`."""

    def setup(self, *, hydra_context: HydraContext, task_function: Any, config: DictConfig) -> None:
        hydra_context = HydraContext(config_loader=CachingConfigLoader.wrap(hydra_context.config_loader),
                                     callbacks=hydra_context.callbacks)
        super().setup(hydra_context=hydra_context, task_function=task_function, config=config)

    def validate_batch_is_legal(self, batch) -> None:
        """Hydra's check that every job of ``batch`` composes (a composition per job), except for
        jobs the command line's guard composed and checked already (:func:`pipelines.cli.checked_jobs`)."""
        from pipelines.cli import checked_jobs

        if checked_jobs(str(self.config.hydra.job.config_name), batch):
            return
        super().validate_batch_is_legal(batch)

    def sweep(self, arguments: list[str]) -> Any:
        from pipelines import warm_workers

        warm_workers.wait()  # the parallel launcher's workers, warming since the process began
        return super().sweep(arguments)
