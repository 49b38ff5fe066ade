"""Batched longitudinal vehicle physics: kinematics, IDM, and the platoon rollout engine."""
