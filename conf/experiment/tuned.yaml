# @package _global_
# Our tuned settings: at most paper_final's 5000 iterations, far lower MSE.
# >>> PLACEHOLDER: these values are not tuned yet; replace them with the tuned ones. <<<
defaults:
  - override /strategy: theta
  - override /schedule: geometric
  - override /target: heightfield

iterations: 5000          # must stay <= 5000 (paper_final's budget)
step_size: 0.05
resolution: 8
boundary: open
schedule:
  t0: 1.0
  gamma: 0.999
ndf:
  theta_bins: 9
  phi_bins: 1
