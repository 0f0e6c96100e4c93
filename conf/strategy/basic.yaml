# The basic move strategy (see ndf2hf.annealing.STRATEGIES).
defaults:
  - /schema/strategy/basic@_here_
  - _self_

name: basic
chains: 1                 # parallel annealing chains (threads); the best chain wins
chain_mode: independent   # independent | tempering (parallel tempering)
