# One Slurm job per sweep job (submitit): hydra/launcher=slurm [hydra.launcher.partition=cpu]
#
# A job is one CPU process: the simulator plus `threads` torch threads (the agents run on the CPU) and a
# replay buffer of 7.7 kB per transition (two int8 observations): up to 2.3 GB for agent=fast (3·10⁵
# transitions), 7.7 GB for agent=paper (10⁶).
# Runs checkpoint as they go (launch/train.py every train.checkpoint_every transitions, launch/rlhf.py
# every round) and rerunning a job continues it, so submitit requeues a job that hits its time limit
# (max_num_timeout times) instead of asking for the report's multi-day wall time.
# The jobs must reach the MLflow store: set MLFLOW_TRACKING_URI (or mlflow.tracking_uri=) to a tracking
# server or a PostgreSQL database (README, "Tracking server"); a sqlite file on NFS is not safe for many writers.
defaults:
  - submitit_slurm

timeout_min: 1440          # 24 h per allocation; a longer run is requeued and resumes from its checkpoint
max_num_timeout: 5         # requeues after a timeout or preemption (6 days at most in all)
signal_delay_s: 300        # warn the job 5 min before its limit (submitit requeues it then)
cpus_per_task: 3           # threads=2 torch threads + the simulator
mem_gb: 12                 # enough for agent=paper's full buffer; 4 GB do for agent=fast
gpus_per_node: 0
tasks_per_node: 1
nodes: 1
array_parallelism: 64      # jobs of the sweep running at once (each writes to MLflow every 10 s)
partition: null            # your cluster's CPU partition
account: null
setup:                     # run before each job, e.g. activate the project's environment
  - export MLFLOW_DISABLE_TELEMETRY=true
