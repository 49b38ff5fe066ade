"""Figures (matplotlib, Agg backend), each saved as a PNG atomically; the experiments, the report
and the commands draw through this package. ``plotting.rollouts`` draws a physics Rollout
(heat maps, traces); ``plotting.charts`` draws plain arrays and dicts (the experiments' figures).
Import the submodules lazily: matplotlib is heavy."""
