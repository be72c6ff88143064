# @package model
# Query bank size sweep (paper RQ1: 4 / 8 / 16 per bank): select with +model/variant=queries_4
queries_per_bank: 4
