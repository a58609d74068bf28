# experiments/authors-table.yaml with the table read through a GP regression (our gp_map:
# Matern 5/2 ARD, constant mean) instead of bilinear interpolation; the paper says its map is
# a GP. (The authors' Sim/main_with_gp.jl fits an isotropic squared-exponential GP with zero
# mean and multiplies the CAV weights by 3; that script is not reproduced.)
pipeline: authors-table.yaml
set:
  stages.table:
    kind: weight_table
    params: {path: ../shared/data/authors_weight_table_81_TE.csv, format: authors}
  stages.map:
    kind: gp_map
    inputs: {cells: table}
