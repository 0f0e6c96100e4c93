# A measured topography: any 2-D file SurfaceTopography reads (AFM .di, .top, optical profiler .sur,
# .plu, NetCDF, x3p, ...). Heights h[y, x], spacings dx (x) and dy (y) and the unit come from the
# file; the run's own spacing follows it unless dx/dy are set. Facets with a missing point are
# dropped. Real surfaces are smooth: set ndf.theta_max to a few degrees (see the README).
#   python -m pipelines.synthesize target=measured target.path=scan.di strategy=projection \
#          resolution=256 boundary=periodic ndf.theta_max=20
defaults:
  - /schema/target/measured@_here_
  - _self_

name: measured
path: ???
detrend: plane              # plane (least-squares plane removed) | none | curvature
