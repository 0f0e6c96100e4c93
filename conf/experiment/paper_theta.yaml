# @package _global_
# Seed paper, section 3.1, figure 5: the theta strategy against the random 8x8 reference surface.
# The paper's settings are pinned here even where they equal today's defaults.
defaults:
  - override /strategy: theta
  - override /schedule: geometric
  - override /target: heightfield

iterations: 1000
step_size: 0.5
resolution: 8
boundary: open
schedule:
  t0: 1000.0
  gamma: 0.99
ndf:
  theta_bins: 9
  phi_bins: 1
