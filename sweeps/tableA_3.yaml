# W&B sweep for thesis Table A.3: two noisy satellites with different sigma.
# It drives the same entry point as the Hydra multirun (python -m spacemarl.run +experiment=tableA_3),
# one W&B run per cell and seed, in RUN mode (hydra.mode=RUN), logging to csv and wandb.
#   wandb sweep sweeps/tableA_3.yaml   # prints a sweep id
#   wandb agent <entity>/<project>/<sweep id>   # as many agents as you like, one per core
# The cells land in multirun/tableA_3/wandb/<cell>; then: python -m spacemarl.report multirun/tableA_3/wandb
# Change `budget` below (smoke | quick | thesis) and the seed list to taste.
name: tableA_3
program: spacemarl/run.py
method: grid
metric:
  name: eval/reward
  goal: maximize
command:
  - ${env}
  - python
  - -m
  - spacemarl.run
  - +experiment=tableA_3
  - hydra.mode=RUN
  - hydra.run.dir=multirun/tableA_3/wandb/${hydra.job.override_dirname}
  - logger.backends=[csv,wandb]
  - ${args_no_hyphens}
parameters:
  budget:
    value: quick
  seed:
    values: [0, 1]
