"""`pbvs study`: a grid of runs (law x theta_x x any node parameter), run in parallel, compared.

spec.py the study's runs from a YAML spec or a preset, every key checked; runner.py runs them
(graph runs as `pbvs launch` subprocesses, each in a DDS domain of its own, or the kinematic loop);
results.py the resumable results directory; page.py its CSV and index.html.
"""
