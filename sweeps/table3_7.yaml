# W&B sweep for thesis Table 3.7: the noisy satellite typed noise_agent or agent.
# It drives the same entry point as the Hydra multirun (python -m spacemarl.run +experiment=table3_7),
# one W&B run per cell and seed, in RUN mode (hydra.mode=RUN), logging to csv and wandb.
#   wandb sweep sweeps/table3_7.yaml   # prints a sweep id
#   wandb agent <entity>/<project>/<sweep id>   # as many agents as you like, one per core
# The cells land in multirun/table3_7/wandb/<cell>; then: python -m spacemarl.report multirun/table3_7/wandb
# Change `budget` below (smoke | quick | thesis) and the seed list to taste.
name: table3_7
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
  - +experiment=table3_7
  - hydra.mode=RUN
  - hydra.run.dir=multirun/table3_7/wandb/${hydra.job.override_dirname}
  - logger.backends=[csv,wandb]
  - ${args_no_hyphens}
parameters:
  budget:
    value: quick
  seed:
    values: [0, 1]
  env.noise_agent_type:
    values: [true, false]
  env.noise_sigma:
    values: ["[1.0]", "[0.5]", "[0.1]"]
