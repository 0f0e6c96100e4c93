# T_k = t0 * ln(2) / ln(k + 2).
defaults:
  - /schema/schedule/logarithmic@_here_
  - _self_

name: logarithmic
t0: 1000.0
