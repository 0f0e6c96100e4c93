# hydra/sweeper=cached (the default here): Hydra's basic sweeper (same grammar, same jobs, same
# order), composing each job's config once per set of config-group choices instead of from
# scratch per job (hydra_plugins/ndf2hf_sweeper/ndf2hf_sweeper.py). hydra/sweeper=basic is Hydra's own.
_target_: hydra_plugins.ndf2hf_sweeper.ndf2hf_sweeper.CachedBasicSweeper
max_batch_size: null
params: null
