# A tabulated NDF: a CSV with columns theta_lo_deg, theta_hi_deg, phi_lo_deg, phi_hi_deg, value
# (as written by NDF.to_csv, e.g. a run's target_ndf.csv). The loss bins (ndf.*) must be the
# table's bins or coarser ones whose edges are a subset of its edges.
defaults:
  - /schema/target/tabulated@_here_
  - _self_

name: tabulated
path: ???
