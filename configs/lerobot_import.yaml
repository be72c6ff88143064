# scripts/lerobot_import.py (schema: LeRobotImportConfig in the script). Hydra logs to stdout
# and keeps no output folder: the dataset (export) or the cache entry (import) is the output.
defaults:
  - lerobot_import_schema
  - override hydra/job_logging: stdout
  - _self_

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
