# The reward-only mode: reward learning from a recorded pool of episodes, no policy, the reward judged exactly at
# every budget of labels (docs/algorithm.md#the-reward-only-mode):
#   python launch/reward_only.py [query=idrl] [reward_model=cnn] [seed=1]
#   python launch/reward_only.py -m +experiment=reward_study      # the query strategies' study, one parent run
# Compose: reward_model=linear|linear_report|cnn|cnn_small|cnn_report|cnn_egocentric
#          query=random|disagreement|entropy|info_gain|idrl|outcomes  feedback=synthetic|person
#          +strategy=<name> (conf/strategy/: a query strategy with its ensemble)  agent=<the pool's policies'>
defaults:
  - sim: default
  - agent: fast                             # the forward-RL policies whose episodes fill the pool
  - reward_model: linear
  - query: random
  - feedback: synthetic
  - reward_only_schema@reward_only          # the blocks below are checked against bridge/configs.py's schemas
  - pool_schema@pool
  - mlflow_schema@mlflow
  - override hydra/callbacks: mlflow_sweep   # a parent MLflow run per -m sweep
  - _self_

seed: 0
envs: 16                      # sub-environments of the pool's forward-RL training
threads: 2
device: auto

reward_only:
  budgets: [10, 25, 50, 100, 200, 400]    # labels at which the reward is judged exactly (the last ends the run)
  labels_per_fit: 10          # queries between two fits of the reward models
  gamma: ${agent.sac.gamma}   # discount of returns in preferences and in the judge
  judge_tasks: null           # judge at most this many tasks of each part, a fixed sample (null: all)
  judge_parts: null           # [heldout]: judge the held-out part only (null: both where the task holds something out)

pool:                         # what the queries are drawn from, per seed (made once per machine, recorded per run)
  random_episodes: 1000       # uniformly random play on training tasks
  policy_frames: [2000, 5000, 10000]   # forward RL on θ* snapshotted at these transitions (one training, shared)
  episodes_per_policy: 500    # sampled episodes of each snapshot
  policy_seed: 0

reward_model:
  trainer:
    buffer: 400               # ≥ the last budget (checked): every label counts in every fit

mlflow:
  experiment: bridge-reward-only
  tracking_uri: null          # null: $MLFLOW_TRACKING_URI, else sqlite:///outputs/mlflow.db

name: reward-${hydra:runtime.choices.reward_model}-${hydra:runtime.choices.query}-${hydra:runtime.choices.feedback}-seed${seed}
progress: true

hydra:
  run:
    dir: outputs/reward_only/${name}
  sweep:
    dir: outputs/reward_only-sweeps/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${name}-${sweep_job_key:${hydra:overrides.task}}
  job:
    chdir: false
