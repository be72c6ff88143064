# @package model
# Ablation (paper, Table "Component ablations"): select with +model/variant=no_corresponding_access
variant: no_corresponding_access
