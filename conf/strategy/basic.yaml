# The basic move strategy (see ndf2hf.anneal.STRATEGIES).
defaults:
  - /schema/strategy/basic@_here_
  - _self_

name: basic
