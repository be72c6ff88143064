# @package model
# The full model (the ablations' reference): select with +model/variant=mopa
variant: mopa
queries_per_bank: 8
