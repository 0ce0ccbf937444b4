# W&B sweep for thesis Table 3.5: goal sharing versus hidden goals on the two-satellite crossing scenarios.
# It drives the same entry point as the Hydra multirun (python -m spacemarl.run +experiment=table3_5),
# one W&B run per cell and seed, in RUN mode (hydra.mode=RUN), logging to csv and wandb.
#   wandb sweep sweeps/table3_5.yaml   # prints a sweep id
#   wandb agent <entity>/<project>/<sweep id>   # as many agents as you like, one per core
# The cells land in multirun/table3_5/wandb/<cell>; then: python -m spacemarl.report multirun/table3_5/wandb
# Change `budget` below (smoke | quick | thesis) and the seed list to taste.
name: table3_5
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
  - +experiment=table3_5
  - hydra.mode=RUN
  - hydra.run.dir=multirun/table3_5/wandb/${hydra.job.override_dirname}
  - logger.backends=[csv,wandb]
  - ${args_no_hyphens}
parameters:
  budget:
    value: quick
  seed:
    values: [0, 1]
  env.goal_sharing:
    values: [true, false]
