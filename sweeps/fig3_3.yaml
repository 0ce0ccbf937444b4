# W&B sweep for thesis Figure 3.3: learning curves of SpaceMARL (scratch, transfer), Global and Local RMAPPO.
# It drives the same entry point as the Hydra multirun (python -m spacemarl.run +experiment=fig3_3),
# one W&B run per cell and seed, in RUN mode (hydra.mode=RUN), logging to csv and wandb.
#   wandb sweep sweeps/fig3_3.yaml   # prints a sweep id
#   wandb agent <entity>/<project>/<sweep id>   # as many agents as you like, one per core
# The cells land in multirun/fig3_3/wandb/<cell>; then: python -m spacemarl.report multirun/fig3_3/wandb
# Change `budget` below (smoke | quick | thesis) and the seed list to taste.
name: fig3_3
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
  - +experiment=fig3_3
  - hydra.mode=RUN
  - hydra.run.dir=multirun/fig3_3/wandb/${hydra.job.override_dirname}
  - logger.backends=[csv,wandb]
  - ${args_no_hyphens}
parameters:
  budget:
    value: quick
  seed:
    values: [0, 1]
  method:
    values: ["spacemarl", "spacemarl_transfer", "rmappo_global", "rmappo_local"]
