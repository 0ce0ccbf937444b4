# W&B sweep for thesis Table 3.6: observation noise sigma on one of 3 satellites.
# It drives the same entry point as the Hydra multirun (python -m spacemarl.run +experiment=table3_6),
# one W&B run per cell and seed, in RUN mode (hydra.mode=RUN), logging to csv and wandb.
#   wandb sweep sweeps/table3_6.yaml   # prints a sweep id
#   wandb agent <entity>/<project>/<sweep id>   # as many agents as you like, one per core
# The cells land in multirun/table3_6/wandb/<cell>; then: python -m spacemarl.report multirun/table3_6/wandb
# Change `budget` below (smoke | quick | thesis) and the seed list to taste.
name: table3_6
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
  - +experiment=table3_6
  - hydra.mode=RUN
  - hydra.run.dir=multirun/table3_6/wandb/${hydra.job.override_dirname}
  - logger.backends=[csv,wandb]
  - ${args_no_hyphens}
parameters:
  budget:
    value: quick
  seed:
    values: [0, 1]
  env.noise_sigma:
    values: ["[0.1]", "[0.2]", "[0.3]", "[0.4]", "[0.5]", "[0.6]", "[0.7]", "[0.8]", "[0.9]", "[1.0]"]
