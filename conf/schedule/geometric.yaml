# T_k = t0 * gamma**k (the seed paper's schedule).
defaults:
  - /schema/schedule/geometric@_here_
  - _self_

name: geometric
t0: 1000.0
gamma: 0.99
