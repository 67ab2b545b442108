"""Ground-vehicle tracking (paper Sec. 4.2.1-4.2.2): the Kalman tracker, its motion
models and compiled kernels."""
