"""Many independent runs: robustness studies (robustness.py, TOML files in studies/), the SUMO paired
comparison (sumo_compare.py, paired.py), its frontier map (sumo_frontier.py), SUMO study points
(sumo_points.py), reports (report.py) and the Dask helpers they share (cluster.py)."""
