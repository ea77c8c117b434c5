"""Camera: calibration (and, later, preprocessing, features and odometry)."""
