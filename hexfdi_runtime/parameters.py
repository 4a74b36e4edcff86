"""The detector's parameter count: one definition, used by :class:`~hexfdi_runtime.Detector` (and
so ``reports/export.json``) and by the training-side ``LstmForestDetector.n_parameters`` (and so
``reports/metrics.json``).

What is counted is every stored number the detector computes with on the vehicle:

- the LSTM layer: ``weight_ih`` (4H, d), ``weight_hh`` (4H, H), ``bias_ih`` and ``bias_hh``
  (4H each), that is 4H d + 4H H + 8H. The forecaster's projection head (H -> d), trained in
  pretraining and never run by the detector, is not counted;
- the forest: 2 per internal node (the feature index and the threshold it compares) and C per
  leaf (its class distribution, C classes).

numpy and the standard library only: never import torch, sklearn, pandas, pyarrow or anything
of ``pipeline`` here (this package runs alone on the vehicle).
"""

from __future__ import annotations


def lstm_parameter_count(n_inputs: int, hidden_size: int) -> int:
    """4H d + 4H H + 8H for one LSTM layer of H units on d inputs (weights and both biases)."""
    H, d = int(hidden_size), int(n_inputs)
    return 4 * H * d + 4 * H * H + 8 * H


def forest_parameter_count(n_tree_nodes: int, n_leaves: int, n_classes: int) -> int:
    """2 per internal node (feature, threshold) + ``n_classes`` per leaf (its class distribution);
    ``n_tree_nodes`` and ``n_leaves`` are totals over the forest's trees."""
    return 2 * (int(n_tree_nodes) - int(n_leaves)) + int(n_classes) * int(n_leaves)


def detector_parameter_count(n_inputs: int, hidden_size: int, n_tree_nodes: int, n_leaves: int,
                             n_classes: int) -> dict[str, int]:
    """``{"n_lstm_parameters", "n_forest_parameters", "n_parameters"}`` (the last the sum) of the
    LSTM + forest detector: H LSTM units on d = ``n_inputs`` signals, a forest of
    ``n_tree_nodes`` nodes of which ``n_leaves`` are leaves, ``n_classes`` classes."""
    lstm = lstm_parameter_count(n_inputs, hidden_size)
    forest = forest_parameter_count(n_tree_nodes, n_leaves, n_classes)
    return {"n_lstm_parameters": lstm, "n_forest_parameters": forest, "n_parameters": lstm + forest}
