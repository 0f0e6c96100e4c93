# @package _global_
# Seed paper, section 3.2, figures 8-9: the final phi runs: 5000 iterations, T0 1500, gamma 0.999,
# steps in [0, 0.1] (the paper reports MSE 1454 at the start, 0.65 at best).
defaults:
  - override /strategy: phi
  - override /schedule: geometric
  - override /target: heightfield

iterations: 5000
step_size: 0.1
resolution: 8
boundary: open
schedule:
  t0: 1500.0
  gamma: 0.999
ndf:
  theta_bins: 9
  phi_bins: 1
