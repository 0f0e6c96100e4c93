# The phi move strategy (paper 2.4): as theta, within the phi sector of the point around the centre.
defaults:
  - /schema/strategy/phi@_here_
  - _self_

name: phi
chains: 1                 # parallel annealing chains (threads); the best chain wins
chain_mode: independent   # independent | tempering (parallel tempering)
phi_sectors: 4   # sectors around the heightfield's centre (figure 2 of the paper)
