# Projection, then annealing to polish (`iterations` moves at most), stopped by a guard once the
# held-out error (ndf.heldout_factor finer bins, as the logged held-out metrics) stops improving
# (ndf2hf.hybrid).
defaults:
  - /schema/strategy/hybrid@_here_
  - _self_

name: hybrid
projection_iters: 60
correlation_length: 4.0
polish_strategy: basic    # basic | theta
polish_refine: 2          # the polish optimises bins this many times finer than the loss bins
guard_patience: 2         # held-out checks without improvement before the polish stops
guard_every: null         # moves between checks (null: max(points, 65536))
polish_step: null         # max height change per polish move (null: a tenth of the RMS edge slope)
polish_schedule: null     # the polish's schedule by name (null: greedy, constant 0)
