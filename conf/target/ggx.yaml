# Analytic ggx NDF: roughness alpha along x (columns), alpha_y along y (rows; null = alpha).
defaults:
  - /schema/target/ggx@_here_
  - _self_

name: ggx
alpha: 0.5
alpha_y: null
