"""The vehicle simulator: unicycle kinematics (eqs 1-3) of every vehicle, and the clock."""
