# The report's headline experiment: python launch/rlhf.py
# Compose: reward_model=linear|linear_report|cnn|cnn_small|cnn_report query=random|disagreement|entropy|info_gain
#          feedback=synthetic|person|human schedule=hyperbolic|constant|inverse_quadratic sim=default|towers
#          presets: +experiment=quick|general|general_friction|rlhf_linear|...|report (conf/experiment/)
defaults:
  - sim: default
  - agent: fast
  - reward_model: linear
  - query: random
  - feedback: synthetic
  - schedule: hyperbolic
  - eval@final_eval.report: report          # the evaluation protocols run on the finished policy (conf/eval/):
  - eval@final_eval.sampled: sampled        #   add one with +eval@final_eval.heldout=heldout, drop one with ~eval@final_eval.sampled
  - override hydra/callbacks: mlflow_sweep   # a parent MLflow run per -m sweep
  - _self_

seed: 0
envs: 16
threads: 2
device: auto             # where the networks run: cpu | cuda | cuda:<index> | auto (the GPU if torch sees one)

rlhf:
  policy_episodes: 1000       # SAC episodes per round
  reward_epochs: 1000         # passes over the reward buffer per round
  reward_batch_size: 32
  reward_buffer: 100          # fit on the last N comparisons (FIFO)
  reward_init: continue       # each round's fit starts from the last round's reward; fresh: from the initial one
  relabel: true               # keep the replay buffer, relabel it after each fit (false: empty it, the original)
  final_episodes: 20000       # SAC on the final reward after the last round ...
  final_policy: continue      # ... from the rounds' policy; fresh: from a new agent, empty buffer
  final_stop_at_success: 0.95 # ... stopping once a greedy probe reaches this on every gap (null: never)
  final_eval_every: 10000     # transitions between probes (the reported figures come from final_eval afterwards)
  final_probe_episodes: 1     # greedy probe episodes per gap, training tasks (the report's task is one episode a gap)
  final_patience: 30000       # ... or once no probe has beaten its best mean success for this many transitions (null: never)
  checkpoint_every: 10000     # transitions between checkpoints inside a round's or the final SAC training
  eval_episodes: 20           # sampled episodes per gap in each round's evaluation
  heldout_pairs: 200          # random-play pairs labelled by θ*, for preference accuracy
  gamma: ${agent.sac.gamma}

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
