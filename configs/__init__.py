"""Hydra's YAML configs, installed as the package data ``mopa_rl.configs``.

A package (not just a folder) so that ``importlib.resources`` and Hydra's ``pkg://mopa_rl.configs``
find it both in a checkout (the editable install maps it here) and in an installed wheel.
"""
