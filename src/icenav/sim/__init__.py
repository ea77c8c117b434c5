"""Under-ice simulator: ice world, anomalies, trajectories, camera and FLS image formation."""
