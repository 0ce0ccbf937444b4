# Ray (pip install 'spacemarl[ray]'): one Ray task per cell.
#   local:    python -m spacemarl.run +experiment=table3_3 hydra/launcher=ray
#             (starts a Ray on this machine, bound to 127.0.0.1, without the dashboard)
#   cluster:  python -m spacemarl.run +experiment=table3_3 budget=thesis hydra/launcher=ray \
#               hydra.launcher.ray.init.address=auto      # or <head ip>:6379, or ray://<head ip>:10001
#             (run on a node of the cluster; the sweep directory must be on storage every node shares)
# Resources per cell: hydra.launcher.ray.remote.num_cpus=<n> (with threads=<n>), ...num_gpus=1 (device=cuda).
_target_: hydra_plugins.spacemarl_launchers.RayLauncher
ray:
  init:                     # ray.init(...): null values are left out
    address: null           # null: start a local Ray; else the cluster to join (then the local-only keys below are ignored)
    num_cpus: ${spacemarl_cores:}
    num_gpus: null
    include_dashboard: false
    _node_ip_address: 127.0.0.1
    object_store_memory: 100000000
  remote:                   # ray.remote(...) of each cell
    num_cpus: 1
    num_gpus: 0
    max_retries: 0
