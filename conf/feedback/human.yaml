# A person answers on a web page (phone or desktop); the loop trains on while answers arrive.
defaults:
  - human_schema
  - _self_

_target_: bridge.rlhf.teachers.HumanFeedback
store_path: ${hydra:runtime.output_dir}/feedback/queries.sqlite
max_pending: 20           # unanswered queries tolerated before the loop waits (0: wait for all, the original);
                          # the last round waits for every answer (its fit is the final reward)
poll_seconds: 2.0
wait_seconds: null        # the longest one wait lasts (null: as long as it takes); what is still unanswered at the
                          # last round's wait is counted as missing (labels/missing) and the run goes on without it
serve: true               # start the page in this process and print its URL
host: 127.0.0.1           # 0.0.0.0 to reach it from a phone (a per-run access token is then required)
port: 8000
show_outcome: false       # show success/failure of each construction
show_gap: true
