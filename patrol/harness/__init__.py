"""Harnesses over the roles: in-process simulator, Monte Carlo batch, latency, up, replay."""
