# scripts/query_analysis.py: Manip vs Mobile query states (schema: QueryAnalysisConfig).
defaults:
  - query_analysis_schema
  - _self_

fraction: 0.2

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
