# scripts/serve.py: the network policy server (schema: ServeConfig in the script). It writes no
# files: Hydra logs to stdout and keeps no output folder.
defaults:
  - serve_schema
  - override hydra/job_logging: stdout
  - _self_

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
