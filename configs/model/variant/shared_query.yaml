# @package model
# Ablation (paper, Table "Component ablations"): select with +model/variant=shared_query
variant: shared_query
