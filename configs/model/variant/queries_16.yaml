# @package model
# Query bank size sweep (paper RQ1: 4 / 8 / 16 per bank): select with +model/variant=queries_16
queries_per_bank: 16
