# Slurm: the cells of a sweep as one job array, `sbatch --array=0-<cells-1>%<array_parallelism>`
# (pip install 'spacemarl[slurm]'). Run from a login node that shares the sweep directory with the
# compute nodes; this process waits for the array, then writes the report into the sweep directory
# (if it is stopped before, `python -m spacemarl.report <sweep dir>` writes it from the cells' files).
#
# Thesis Table 3.3 (8 inclinations x 5 seeds = a 40-task array, at most 40 at once):
#   python -m spacemarl.run +experiment=table3_3 budget=thesis seeds=5 hydra/launcher=submitit_slurm \
#     hydra.launcher.partition=cpu hydra.launcher.timeout_min=720 hydra.launcher.array_parallelism=40 \
#     hydra.sweep.dir=$SCRATCH/spacemarl/table3_3
# A GPU per cell: hydra.launcher.gpus_per_task=1 device=cuda. More threads per cell:
# hydra.launcher.cpus_per_task=4 threads=4. Commands run before each cell (modules, venv):
# 'hydra.launcher.setup=["module load python/3.11","source ~/spacemarl/.venv/bin/activate"]'.
# Each task's Slurm log: <sweep dir>/.submitit/<array id>_<task>/ ; a task that Slurm kills
# (time limit, memory) is marked FAILED in the report with the command that reruns it.
_target_: hydra_plugins.spacemarl_launchers.SubmititSlurmLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
partition: null          # sbatch --partition
timeout_min: 240         # sbatch --time, minutes per cell
cpus_per_task: 1         # sbatch --cpus-per-task (the table multiruns use threads=1)
gpus_per_task: null      # sbatch --gpus-per-task
gpus_per_node: null      # sbatch --gpus-per-node
tasks_per_node: 1
nodes: 1
mem_gb: 8                # sbatch --mem, per cell
name: ${experiment}
array_parallelism: 256   # at most this many cells of the array run at once (--array=...%N)
account: null
qos: null
comment: null
constraint: null
exclude: null
gres: null
cpus_per_gpu: null
mem_per_gpu: null
mem_per_cpu: null
stderr_to_stdout: false
signal_delay_s: 120
max_num_timeout: 0       # requeues after a time-out (add resume=true so that a requeued cell continues)
additional_parameters: {}  # any other sbatch option, e.g. {mail-user: me@example.org, mail-type: END}
setup: null              # shell lines run before each cell
