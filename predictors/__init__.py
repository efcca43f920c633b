"""predictors — evidence sources learned from sensor data.

Preprocessing (EWMA, normalisation, Kalman smoothing), the temporal filter bank,
chi-squared feature selection, per-sensor LSTMs (torch) and MD-DTW, plus the
generic early-prediction evaluation (leave-one-subject-out, F1 at tau, PoF,
PoC). Everything here is generic time-series machinery: no surgery in it.
Submodules are imported explicitly (``from predictors import dtw``) so that
``import predictors`` never pulls in torch.
"""
