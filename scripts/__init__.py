"""The command-line entry points, one Hydra (or argparse) ``main`` per file.

Run from a checkout as ``python scripts/NAME.py``; installed as the package ``mopa_rl.scripts``
with console commands (``mopa-train``, ``mopa-evaluate``, ...; ``[project.scripts]`` in
pyproject.toml). Hydra's ``config_path="../configs"`` then resolves to the package data
``mopa_rl.configs`` (configs/ in a checkout). ``scripts/bench/`` and ``setup.sh`` are not installed.
"""
