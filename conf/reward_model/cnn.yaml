# reward_model=cnn is the CPU-friendly CNN reward, cnn_small; the report's network is reward_model=cnn_report.
defaults:
  - cnn_small
