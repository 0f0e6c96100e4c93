# The theta move strategy (see ndf2hf.annealing.STRATEGIES).
defaults:
  - /schema/strategy/theta@_here_
  - _self_

name: theta
chains: 1                 # parallel annealing chains (threads); the best chain wins
chain_mode: independent   # independent | tempering (parallel tempering)
