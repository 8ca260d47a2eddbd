# One Slurm job per sweep job (submitit): hydra/launcher=slurm [hydra.launcher.partition=cpu]
#
# A job is one CPU process: the simulator in the main thread, which is also one of the `threads` torch threads
# (the agents run on the CPU), so it asks for `threads` CPUs. Its memory is the replay buffer, 7.7 kB per
# transition (two int8 observations), held twice while a checkpoint is written or read back. Measured peaks
# (resident set, full buffer, 2-core CPU): agent=fast (3·10⁵ transitions) 2.8 GB training, 5.1 GB at a
# checkpoint; agent=paper (10⁶) 8.7 GB training, 16.4 GB at a checkpoint: hydra.launcher.mem_gb=17 for it.
# Before submitting, the launcher checks with `sinfo` that a node of the partition has that many CPUs and that
# much memory, and fails with the largest node's figures otherwise; while waiting it logs each job's state and
# pending reason (`squeue`), and cancels the sweep on a reason Slurm never gets over (PartitionConfig, ...).
# Runs checkpoint as they go (launch/train.py every train.checkpoint_every transitions, launch/rlhf.py
# every round). On Slurm's warning signal (signal_delay_s before the time limit), a pre-emption or
# `scancel --signal=TERM`, a job finishes the SAC update it is in, checkpoints (mid-round for launch/rlhf.py)
# and is requeued (max_num_timeout times after a time limit); it continues in the same run folder and MLflow
# run, while the launching process keeps waiting (bridge/cluster/preemption.py).
# The jobs must reach the MLflow store: set MLFLOW_TRACKING_URI (or mlflow.tracking_uri=) to a tracking
# server or a PostgreSQL database (README, "Tracking server"); a sqlite file on NFS is not safe for many writers.
defaults:
  - submitit_slurm

_target_: hydra_plugins.bridge_rlhf.SlurmLauncher   # bridge.cluster.slurm.SlurmLauncher, registered by the sweep callback
timeout_min: 1440          # 24 h per allocation; a longer run is requeued and resumes from its checkpoint
max_num_timeout: 5         # requeues after a time limit (6 days at most in all); pre-emptions do not count
signal_delay_s: 300        # warn the job 5 min before its limit: time for one SAC update and a checkpoint
cpus_per_task: ${oc.select:threads,2}   # the job's torch threads (threads=2), the simulator runs in one of them
mem_gb: 6                  # agent=fast's peak (5.1 GB) with its full buffer; agent=paper: 17
gpus_per_node: 0
tasks_per_node: 1
nodes: 1
array_parallelism: 64      # jobs of the sweep running at once (each writes to MLflow every 10 s)
partition: null            # null: the cluster's default partition; `sinfo -s` lists them
account: null
setup:                     # run before each job, e.g. activate the project's environment
  - export MLFLOW_DISABLE_TELEMETRY=true
