"""The thesis's baselines (REFERENCE.md section 1) and one physics baseline, all on the same windows.

Every model is a scikit-learn estimator (``BaseEstimator``: params in ``__init__``, ``get_params``
/ ``set_params`` / ``clone`` work): ``fit(X, y, sample_weight=None)`` returns self, ``predict(X)``
-> (n,), ``predict_proba(X)`` -> (n, n_classes) with columns in ``self.classes_`` order, and
``n_parameters()`` for cost reports (what it counts is said per model; None when unfitted).

X is (n, L, 6) float32 windows (L = P + 1) of [roll_rate, pitch_rate, yaw_rate, roll_rate_sp,
pitch_rate_sp, yaw_rate_sp], normalised per channel with the training flights' mean/std;
y (n,) classes 0 (healthy) .. N (motor i failed); sample_weight (n,) the class weights
w_c = n / n_c, or None.

=====================  ===========================================================================
name                   model
=====================  ===========================================================================
logistic_regression    sklearn LogisticRegression (lbfgs, multinomial) on the flattened window
svm                    RBF SVC on the flattened window; on more than ``max_train_samples`` windows
                       it is fitted on a seeded stratified subsample (``fit_note_`` says so);
                       probabilities are the softmax of the one-vs-rest decision function (one
                       fit, consistent with ``predict``; not Platt-calibrated)
random_forest          sklearn RandomForestClassifier on the flattened window, class weights via
                       sample_weight
rotation_forest        two aeon RotationForestClassifiers: stage 1 fault vs no fault, stage 2 which
                       motor (faulty windows only); P = [P(h), P(f) P(motor | f)]
mlp                    torch: Linear 256-128-128-64, each + BatchNorm1d + ReLU, then Linear to the
                       classes; weighted cross-entropy, Adam
lstm_classifier        the pre-trained LstmForecaster frozen, a linear + softmax head on h_{P+1}
rate_residual          physics, no learning beyond thresholds: rate tracking error vs per-motor
                       torque signatures from the airframe geometry
=====================  ===========================================================================

Build one from its params.yaml entry with :func:`make_baseline`; :data:`BASELINES` maps names to
classes.

Modules: ``base`` (window checks, the shared estimator base), ``logistic``, ``svm`` (with its BLAS
scoring), ``forests`` (random and rotation forest), ``torch_nets`` (MLP, LSTM classifier and their
training loop), ``residual`` (rate residual), ``registry`` (names -> classes, building from params).
"""

from pipeline.models.baselines.base import N_CHANNELS, as_windows, flatten_windows, stratified_subsample
from pipeline.models.baselines.forests import RandomForestBaseline, RotationForestBaseline
from pipeline.models.baselines.logistic import LogisticRegressionBaseline
from pipeline.models.baselines.registry import BASELINES, baseline_settings, load_saved, make_baseline
from pipeline.models.baselines.residual import RateResidualBaseline, motor_signatures
from pipeline.models.baselines.svm import SvmBaseline
from pipeline.models.baselines.torch_nets import LstmClassifierBaseline, MlpBaseline, MlpNet

__all__ = [
    "load_saved",
    "BASELINES",
    "N_CHANNELS",
    "LogisticRegressionBaseline",
    "LstmClassifierBaseline",
    "MlpBaseline",
    "MlpNet",
    "RandomForestBaseline",
    "RateResidualBaseline",
    "RotationForestBaseline",
    "SvmBaseline",
    "as_windows",
    "baseline_settings",
    "flatten_windows",
    "make_baseline",
    "motor_signatures",
    "stratified_subsample",
]
