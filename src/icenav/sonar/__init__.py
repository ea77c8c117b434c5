"""Forward-looking sonar: geometry (polar <-> Cartesian) and, later, odometry estimators."""
