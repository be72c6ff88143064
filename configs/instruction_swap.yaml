# scripts/instruction_swap.py: does a policy read its instruction? (schema: InstructionSwapConfig)
defaults:
  - instruction_swap_schema
  - _self_

frames: 512

hydra:
  run:
    dir: ${out}
  output_subdir: .hydra
  job:
    chdir: false
