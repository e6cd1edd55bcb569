"""Every benchmark of the project: the simulated cell's cost (``bench.sim``), the policies' decision time
(``bench.policy``), and the scripts beside them. ``robot-app bench`` is their command line."""
