# @package model
# Ablation (paper, Table "Component ablations"): select with +model/variant=no_joint_attention
variant: no_joint_attention
