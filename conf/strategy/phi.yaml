# The phi move strategy (paper 2.4): as theta, within the phi sector of the point around the centre.
defaults:
  - /schema/strategy/phi@_here_
  - _self_

name: phi
phi_sectors: 4   # sectors around the heightfield's centre (figure 2 of the paper)
