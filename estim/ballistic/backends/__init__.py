"""Estimation backends: each takes any sensor model and any motion model.

- `kalman`: the filterpy filters ("kf" on 3-D points, "ekf" and "ukf" on the
  sensor's raw measurements), wrapped so that callers only see values;
- `filter_tracker`: the causal driver of the filters (initialiser, gate,
  restarts) and their batch entry point with RTS smoothing;
- `factor_graph`: the GTSAM factors of the dynamics and graph utilities;
- `smoother`: GTSAM batch Levenberg-Marquardt, ISAM2 and fixed-lag smoothing.

The closed-form baselines ("thesis", "lsq") live in `estim.ballistic.baselines`.
A backend never imports another backend.
"""
