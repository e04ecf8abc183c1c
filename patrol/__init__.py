"""patrol: stochastic patrolling and collision avoidance for a team of UAVs."""

__version__ = "0.1.0"
