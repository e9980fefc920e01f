"""Estimation backends: each takes any sensor model and any motion model.

- `kalman`: the filterpy filters ("kf" on 3-D points, "ekf" and "ukf" on the
  sensor's raw measurements), wrapped so that callers only see values;
- `filter_backend`: the filters as a tracker backend (`parts.Backend`) and their
  batch entry point with RTS smoothing;
- `factor_graph`: the GTSAM factors of the dynamics and graph utilities;
- `gtsam_sensors`: the GTSAM factors of any sensor model (the sensors know no backend);
- `smoother`: GTSAM batch smoothing (Gauss-Newton, Levenberg-Marquardt);
- `online_smoother`: ISAM2 and fixed-lag smoothing as a tracker backend;
- `warm_start`: the batch graph's start with gravity only.

The closed-form baselines ("thesis", "lsq") live in `estim.ballistic.baselines`.
A backend never imports another backend.
"""
