"""Analyses of trained MoPA policies: the paper's ablation table and its analysis figures.

- :mod:`.ablation`: train and evaluate the full model and each ablation variant with the same data,
  seeds and budget (through ``scripts/train.py`` / ``scripts/evaluate.py``), then tabulate.
- :mod:`.attention`: the query banks' attention over the camera patch tokens, read from the
  backbone's own attention probabilities.
- :mod:`.representations`: Manip vs Mobile query states (cosine similarity, t-SNE).
- :mod:`.sources`: checkpoints and observation frames (demo datasets or the MiniHAB simulator).
- :mod:`.plots`: the figures; :mod:`.io`: atomic file writes.

Entry points: ``scripts/ablate.py``, ``scripts/attention_maps.py``, ``scripts/query_analysis.py``.
"""
