# T_k = t0 + (t_end - t0) * k / iterations.
defaults:
  - /schema/schedule/linear@_here_
  - _self_

name: linear
t0: 1000.0
t_end: 0.0
