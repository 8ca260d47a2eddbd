# python launch/label.py run_dir=outputs/rlhf/<name> [host=0.0.0.0] [port=8000] [show_outcome=true]
defaults:
  - override hydra/job_logging: stdout   # log to the terminal only: this script writes no files of its own
  - _self_

run_dir: ???           # the RLHF run; its queue is <run_dir>/feedback/queries.sqlite
host: 127.0.0.1        # 0.0.0.0 opens the page to phones on the network (then an access token is required)
port: 8000             # 0: any free port
token: null            # null: none on 127.0.0.1, a random one per run on any other host
show_outcome: false    # tell the labeller whether each construction succeeded
show_gap: true         # tell the labeller the gap's size

hydra:
  output_subdir: null  # no .hydra/ config copies
  run:
    dir: .
  job:
    chdir: false
