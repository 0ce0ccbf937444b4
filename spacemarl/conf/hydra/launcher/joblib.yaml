# Local cores (the default of the table multiruns, conf/experiment/table3_base.yaml): one cell per
# core, one torch thread per cell. hydra-joblib-launcher's settings; `hydra.launcher.n_jobs=<n>`.
_target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
n_jobs: ${spacemarl_cores:}  # the cores this process may use
backend: null
prefer: processes
require: null
verbose: 0
timeout: null
pre_dispatch: 2*n_jobs
batch_size: auto
temp_folder: null
max_nbytes: null
mmap_mode: r
