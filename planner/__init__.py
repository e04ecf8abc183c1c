"""Planner process: stochastic patrol (eqs 4-8) and deconfliction (eqs 23-31)."""
