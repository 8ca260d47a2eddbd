# Forward RL on a fixed reward: python launch/train.py [agent=paper] [seed=1] [reward=modular] ...
defaults:
  - sim: default
  - agent: fast          # fast (default, measured) | small | paper (the report's annex A.2)
  - eval@final_eval.report: report          # the evaluation protocols run on the finished policy (conf/eval/):
  - eval@final_eval.sampled: sampled        #   add one with +eval@final_eval.heldout=heldout, drop one with ~eval@final_eval.sampled
  - train_schema@train                      # checked against bridge/configs.py's schemas
  - mlflow_schema@mlflow
  - override hydra/callbacks: mlflow_sweep   # a parent MLflow run per -m sweep
  - _self_

seed: 0
envs: 16                 # sub-environments stepped together
reward: linear           # linear (θ*, the report's Table 1) | modular (Vallat's variant)
threads: 2               # torch threads
device: auto             # where the networks run: cpu | cuda | cuda:<index> | auto (the GPU if torch sees one)

train:
  total_frames: 300000   # environment transitions (both robots' actions); null: total_episodes ends it
  total_episodes: null   # also stop after this many episodes
  frames_per_batch: 64
  eval_every: 10000      # a greedy probe of every gap (it decides when to stop; final_eval gives the figures)
  eval_episodes: 100     # probe episodes per gap, on training tasks
  checkpoint_every: 20000
  stop_at_success: 0.95  # stop once the probe's greedy success reaches this on every gap; null: the whole budget
  patience: null         # or once no probe has beaten its best mean success for this many transitions (null: never)
  success_window: 100    # episodes in the training-success moving average

mlflow:
  experiment: bridge-forward-rl
  tracking_uri: null     # null: $MLFLOW_TRACKING_URI, else sqlite:///outputs/mlflow.db

name: forward-${agent.name}-${reward}-seed${seed}
resume: null             # a run folder to continue; by default rerunning the same command continues its folder
progress: true           # progress bar

hydra:
  run:
    dir: outputs/train/${name}
  sweep:
    dir: outputs/train-sweeps/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${name}-${sweep_job_key:${hydra:overrides.task}}  # a folder per job, whatever the sweep varies
  job:
    chdir: false
