# @package _global_
# Seed paper, section 3.1, figures 6-7: the phi strategy, gamma raised to 0.999 (else as paper_theta).
defaults:
  - override /strategy: phi
  - override /schedule: geometric
  - override /target: heightfield

iterations: 1000
step_size: 0.5
resolution: 8
boundary: open
schedule:
  t0: 1000.0
  gamma: 0.999
ndf:
  theta_bins: 9
  phi_bins: 1
