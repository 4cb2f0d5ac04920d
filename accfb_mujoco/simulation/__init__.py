"""The simulation: the MuJoCo plant read from its MJCF file, and the closed loops that run on it
(single runs, batches, Monte Carlo, sweeps and the baselines' comparison). MuJoCo lives here."""
