# W&B sweep for thesis Table 3.4: three tasks x Global RMAPPO / Local RMAPPO / SpaceMARL.
# It drives the same entry point as the Hydra multirun (python -m spacemarl.run +experiment=table3_4),
# one W&B run per cell and seed, in RUN mode (hydra.mode=RUN), logging to csv and wandb.
#   wandb sweep sweeps/table3_4.yaml   # prints a sweep id
#   wandb agent <entity>/<project>/<sweep id>   # as many agents as you like, one per core
# The cells land in multirun/table3_4/wandb/<cell>; then: python -m spacemarl.report multirun/table3_4/wandb
# Change `budget` below (smoke | quick | thesis) and the seed list to taste.
name: table3_4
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
  - +experiment=table3_4
  - hydra.mode=RUN
  - hydra.run.dir=multirun/table3_4/wandb/${hydra.job.override_dirname}
  - logger.backends=[csv,wandb]
  - ${args_no_hyphens}
parameters:
  budget:
    value: quick
  seed:
    values: [0, 1]
  setup:
    values: ["rendezvous", "cluster", "trailing"]
  method:
    values: ["rmappo_global", "rmappo_local", "spacemarl"]
