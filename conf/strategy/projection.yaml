# Rank matching of the facets to the target, then least-squares integration (FFT periodic, DCT open),
# iterated until the binned MSE stalls (ndf2hf.projection). `iterations`, `step_size` and `schedule`
# are not used (and not logged). Other options and their defaults: ndf2hf/options.py.
defaults:
  - /schema/strategy/projection@_here_
  - _self_

name: projection
projection_iters: 100     # at most this many projection iterations
rtol: 0.001               # stop once the MSE improved by less than this (relative) ...
patience: 3               # ... this many iterations in a row
correlation_length: 4.0   # of the Gaussian random starting surface, in cells: surface character
relaxation: 1.0           # h <- h + relaxation * (P(h) - h)
stretched_sectors: 16     # azimuth sectors of the 2-D matching for anisotropic GGX (Beckmann: sliced OT)
