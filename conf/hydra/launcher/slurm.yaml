# One Slurm job per sweep job (submitit): hydra/launcher=slurm [hydra.launcher.partition=cpu]
# A job asks for `threads` CPUs and mem_gb of memory (the replay buffer, held twice at a checkpoint; agent=paper
# needs mem_gb=17); the launcher checks both against `sinfo` before submitting, logs each job's state while it
# waits, and a job warned before its time limit or pre-empted checkpoints and is requeued into the same run.
# The jobs must reach the MLflow store: a tracking server or PostgreSQL, not a sqlite file on NFS (docs/cluster.md).
defaults:
  - submitit_slurm

_target_: hydra_plugins.bridge_rlhf.SlurmLauncher   # bridge.cluster.slurm.SlurmLauncher, registered by the sweep callback
timeout_min: 1440          # 24 h per allocation; a longer run is requeued and resumes from its checkpoint
max_num_timeout: 5         # requeues after a time limit (6 days at most in all); pre-emptions do not count
signal_delay_s: 300        # warn the job 5 min before its limit: time for one SAC update and a checkpoint
cpus_per_task: ${oc.select:threads,2}   # the job's torch threads (threads=2), the simulator runs in one of them
mem_gb: 6                  # agent=fast with its full buffer; agent=paper: 17
gpus_per_node: 0
tasks_per_node: 1
nodes: 1
array_parallelism: 64      # jobs of the sweep running at once (each writes to MLflow every 10 s)
partition: null            # null: the cluster's default partition; `sinfo -s` lists them
account: null
setup:                     # run before each job, e.g. activate the project's environment
  - export MLFLOW_DISABLE_TELEMETRY=true
