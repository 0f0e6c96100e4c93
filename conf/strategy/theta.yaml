# The theta move strategy (see ndf2hf.anneal.STRATEGIES).
defaults:
  - /schema/strategy/theta@_here_
  - _self_

name: theta
