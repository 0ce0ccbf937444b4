# @package _global_
# method=asynccomarl_marl: thesis Table 4.4's "MARL" variant (SPEC 7): AsyncCoMARL with the graph
# transformer replaced by an MLP on the mean of the active neighbours' node features, same masks.
defaults:
  - asynccomarl

model:
  graph_encoder: mean
