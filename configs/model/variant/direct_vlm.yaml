# @package model
# Ablation (paper, Table "Component ablations"): select with +model/variant=direct_vlm
variant: direct_vlm
