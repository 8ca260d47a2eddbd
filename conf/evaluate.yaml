# python launch/evaluate.py run_dir=outputs/<train|rlhf>/<name> [eval=heldout|layouts|report|sampled|friction|beyond]
# Evaluates a finished or checkpointed run's policy on the run's own task (its sim settings) with one protocol
# (conf/eval/), prints a per-gap table, logs into the run's MLflow run and saves pictures of failures.
defaults:
  - eval: heldout
  - override hydra/job_logging: stdout   # log to the terminal only
  - _self_

run_dir: ???           # a run folder with a checkpoint/ (launch/train.py or launch/rlhf.py)
seed: null             # null: the run's own seed (the protocol's episodes use their own seed stream)
threads: 2
device: auto             # where the networks run: cpu | cuda | cuda:<index> | auto (the GPU if torch sees one)
mlflow: true           # log the figures and pictures into the run's MLflow run

hydra:
  output_subdir: null  # no .hydra/ config copies
  run:
    dir: .
  job:
    chdir: false
