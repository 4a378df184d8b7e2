"""The Fetch: kinematics, lamp IK, timing, base placement and sweeps, and the robot backends."""
