# The default run: SpaceMARL on Clohessy-Wiltshire rendezvous, 3 agents, 3 fixed obstacles.
# Values live in spacemarl/config.py; this file only chooses group options.
defaults:
  - base
  - env: cw
  - task: rendezvous
  - info_mode: graph
  - algorithm: spacemarl
  - model: graph
  - budget: quick
  - logger: csv
  - _self_

hydra:
  run:
    dir: outputs/${experiment}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${experiment}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        exclude_keys: [experiment, budget, logger, resume]
