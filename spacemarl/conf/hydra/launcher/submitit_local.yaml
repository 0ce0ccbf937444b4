# Local processes through submitit (pip install 'spacemarl[slurm]'): the same worker and files as
# submitit_slurm, on this machine and without a scheduler (every cell at once), to rehearse a
# Slurm sweep. Each cell's log: <sweep dir>/.submitit/<job id>/.
#   python -m spacemarl.run +experiment=table3_6 budget=smoke hydra/launcher=submitit_local
_target_: hydra_plugins.spacemarl_launchers.SubmititLocalLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 240
cpus_per_task: 1
gpus_per_node: null
tasks_per_node: 1
nodes: 1
mem_gb: null
name: ${experiment}
stderr_to_stdout: false
