# @package _global_
# Our tuned settings for the paper's problem (random 8x8 target, 9 theta bins, flat start), within
# paper_final's 5000 iterations. The paper's T0 = 1000-1500 is far above the size of one move's MSE
# change (~0.1-10), so its walk is almost random; a temperature scaled to the moves descends.
# Measured on 20 random 8x8 targets: best/initial MSE at most 7e-9 (paper_final: ~3e-4 to 9e-4).
defaults:
  - override /strategy: basic
  - override /schedule: geometric
  - override /target: heightfield

iterations: 5000
step_size: 0.2
resolution: 8
boundary: open
schedule:
  t0: 0.1
  gamma: 0.9975
ndf:
  theta_bins: 9
  phi_bins: 1
