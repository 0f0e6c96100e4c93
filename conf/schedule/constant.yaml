# T_k = t0.
defaults:
  - /schema/schedule/constant@_here_
  - _self_

name: constant
t0: 1000.0
