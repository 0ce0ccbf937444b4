# GCS, Graph-based Coordination Strategy (Ruan et al. 2022; thesis chapter 4 baseline, Table 4.2): a graph
# generator (GAT encoder + pairwise Bernoulli decoder), the sampled graph pruned to a DAG, agents acting in
# its topological order on their parents' actions, NOTEARS acyclicity penalty; on asyncMAPPO (Table B.1).
# Every hyperparameter and the source of its default (Amanda-1997/GCS_aamas337, thesis Tables B.1/B.2):
# GCSConfig in spacemarl/algorithms/gcs.py. Needs model=mlp (method=gcs sets it).
defaults:
  - GCSConfig
  - _self_

name: gcs
