# Analytic beckmann NDF: roughness alpha along x (columns), alpha_y along y (rows; null = alpha).
defaults:
  - /schema/target/beckmann@_here_
  - _self_

name: beckmann
alpha: 0.5
alpha_y: null
