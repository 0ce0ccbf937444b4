# @package _global_
# Shared by the chapter 3 experiments (fig3_3, table3_2 ... table3_7, tableA_3): the experiment is
# one Hydra multirun over the table's cells (hydra.sweeper.params in each file) and seeds, run in
# parallel on the local cores by the joblib launcher, one torch thread per job; when it ends, the
# report callback writes report.md / report.csv / report.png into the sweep directory.
#   seeds:     `seeds=3` (default budget.seeds: smoke 1, quick 2, thesis 5) or `seed=0,4,7`
#   one cell:  name its values, e.g. `env.inclination_deg=28 seed=1 hydra.sweep.dir=<sweep dir>`
#   parallel:  hydra.launcher.n_jobs=<n> (default: the cores this process may use)
#   elsewhere: hydra/launcher=submitit_slurm (a Slurm job array), submitit_local or ray (a local Ray or
#              an existing cluster): conf/hydra/launcher/*.yaml
defaults:
  - override /hydra/launcher: joblib

threads: 1
logger:
  progress_bar: false

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      seed: ${spacemarl_seeds:${seeds},${budget.seeds}}
  job:
    config:
      override_dirname:
        exclude_keys: [experiment, budget, budget.total_frames, budget.transfer_frames, budget.eval_episodes,
                       budget.num_envs, budget.eval_every, budget.checkpoint_every, budget.checkpoint_minutes,
                       budget.seeds, logger, logger.backends, logger.progress_bar, resume, seeds, methods, threads,
                       device, hydra.launcher.n_jobs]
  callbacks:
    report:
      _target_: spacemarl.report.callback.ReportCallback
      keep_going: true
