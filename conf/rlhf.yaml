# The report's headline experiment: python launch/rlhf.py
# Compose: reward_model=linear|linear_report|cnn|cnn_small|cnn_report|cnn_egocentric
#          query=random|disagreement|entropy|info_gain|outcomes  feedback=synthetic|person|human
#          schedule=hyperbolic|constant|inverse_quadratic  sim=default|towers  agent=fast|small|paper|egocentric
#          presets: +experiment=<name> (conf/experiment/); +debug=rlhf shrinks any run to seconds
defaults:
  - sim: default
  - agent: fast
  - reward_model: linear
  - query: random
  - feedback: synthetic
  - schedule: hyperbolic
  - eval@final_eval.report: report          # the evaluation protocols run on the finished policy (conf/eval/):
  - eval@final_eval.sampled: sampled        #   add one with +eval@final_eval.heldout=heldout, drop one with ~eval@final_eval.sampled
  - rlhf_schema@rlhf                        # the blocks below are checked against bridge/configs.py's schemas
  - train_schema@final_train
  - mlflow_schema@mlflow
  - override hydra/callbacks: mlflow_sweep   # a parent MLflow run per -m sweep
  - _self_

seed: 0
envs: 16
threads: 2
device: auto             # where the networks run: cpu | cuda | cuda:<index> | auto (the GPU if torch sees one)

rlhf:
  policy_episodes: 1000       # SAC episodes per round
  relabel: true               # keep the replay buffer, relabel it after each fit (false: empty it, the original)
  final_policy: continue      # the final training starts from the rounds' policy; fresh: a new agent, empty buffer
  checkpoint_every: 10000     # transitions between checkpoints inside a round's SAC training
  eval_episodes: 20           # sampled episodes per gap in each round's evaluation
  heldout_pairs: 200          # random-play pairs labelled by θ*, for preference accuracy
  judge: true                 # each round's reward judged exactly on every episode of the tasks (reward_exact/*)
  judge_tasks: null           # ... on at most this many tasks of each part, a fixed sample (null: all)
  exploration_bonus: 0.0      # RUNE's β_0: the policy is paid the members' mean + β·std (0: off; ≥ 2 members)
  exploration_decay: 1.0e-4   # ρ: β = β_0·(1 − ρ)^t after t policy transitions
  gamma: ${agent.sac.gamma}

final_train:                  # SAC on the final reward after the last round: the keys of train.* (conf/train.yaml)
  total_frames: null          # no transition budget: total_episodes ends it
  total_episodes: 20000
  frames_per_batch: 64
  eval_every: 10000           # transitions between greedy probes on training tasks (final_eval gives the figures)
  eval_episodes: 1            # probe episodes per gap (the report's task is one episode a gap)
  checkpoint_every: 10000
  stop_at_success: 0.95       # stop once a probe reaches this on every gap (null: never)
  patience: 30000             # or once no probe has beaten its best mean success for this many transitions (null: never)
  success_window: 100

mlflow:
  experiment: bridge-rlhf
  tracking_uri: null          # null: $MLFLOW_TRACKING_URI, else sqlite:///outputs/mlflow.db

name: rlhf-${hydra:runtime.choices.reward_model}-${hydra:runtime.choices.query}-${hydra:runtime.choices.feedback}-q${schedule.total_queries}-seed${seed}
progress: true

hydra:
  run:
    dir: outputs/rlhf/${name}
  sweep:
    dir: outputs/rlhf-sweeps/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${name}-${sweep_job_key:${hydra:overrides.task}}  # a folder per job, whatever the sweep varies
  job:
    chdir: false
