# @package _global_
# Thesis Figure 4.2: the graph transformer's attention of agent 0 at three decision times (first,
# middle and last decision of one evaluation episode) in asynchronous Cooperative Navigation with
# n = 5, beside the entities' positions. One run (not a multirun): train, then draw
# <run dir>/fig4_2.png from the run's checkpoint (entry fig4_2: spacemarl/report/fig4_2.py; redraw with
# `python -m spacemarl.report.fig4_2 <run dir>` or `python -m spacemarl.evaluate checkpoint=<run dir>
# attention=fig.png`).
# The learner is the one `/method` entry below, AsyncCoMARL (any graph method works: method=<name>).
#   python -m spacemarl.run +experiment=fig4_2 budget=quick [seed=S]
defaults:
  - /method: asynccomarl
  - override /env: async_satellite

experiment: fig4_2
entry: fig4_2
env:
  n_agents: 5
