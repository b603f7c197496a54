"""The closed loop: one control period's parts, the rollout that scans them, metrics, a run's inputs."""
