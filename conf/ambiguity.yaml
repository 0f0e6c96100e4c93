# python -m pipelines.ambiguity [overrides]
# One target NDF, K surfaces that differ in seed, strategy, correlation length and (spectral) Hurst
# exponent; how far apart are they in height statistics, masking, joint masking-shadowing (G2 against
# Smith's two forms) and rendered appearance? (pipelines/ambiguity.py)
defaults:
  - ambiguity_schema
  - _self_

common:                       # synthesis overrides (conf/config.yaml keys) shared by every surface
  - target=ggx
  - target.alpha=0.5
  - resolution=256
  - boundary=periodic
surfaces:                     # one override list per surface: correlation length, then the Hurst exponent
  - [strategy=projection, seed=0, strategy.correlation_length=2]
  - [strategy=projection, seed=1, strategy.correlation_length=4]
  - [strategy=projection, seed=2, strategy.correlation_length=8]
  - [strategy=hybrid, seed=3, strategy.correlation_length=16, iterations=1000000]
  - [strategy=spectral, seed=4, strategy.correlation_length=8, strategy.hurst=0.5]
  - [strategy=spectral, seed=5, strategy.correlation_length=8, strategy.hurst=0.9]
mlflow:
  tracking_uri: null
  experiment: ndf2hf

hydra:
  job:
    chdir: false
  run:
    dir: outputs/ambiguity/${now:%Y-%m-%d_%H-%M-%S}
