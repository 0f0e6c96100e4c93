# The NDF measured on a heightfield. With path: null (the default) the heightfield is generated:
# the seed paper's random 8x8 reference surface (i.i.d. uniform heights in [0, amplitude)).
defaults:
  - /schema/target/heightfield@_here_
  - _self_

name: heightfield
path: null              # a .npy (float array h[y, x]) or grayscale .png file; null = generate
height_scale: 1.0       # multiplies the heights read from path (a PNG reads as [0, 1])
generator: uniform      # uniform | gaussian | sinusoid (ndf2hf.surfaces.GENERATORS), when path is null
generator_resolution: 8
generator_seed: 2024
amplitude: 1.0          # for the uniform and sinusoid generators
generator_options: {}   # further generator parameters, e.g. {alpha: 0.5, correlation_length: 4}
boundary: null          # null = the top-level boundary
dx: null                # null = the top-level dx
