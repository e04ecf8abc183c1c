"""Onboard process: emergency collision avoidance (eqs 18-22) and target tracking for one UAV."""
