"""The numerics: the estimator, its equation sets and quadratures, the controller, the reference,
noise, baselines, error figures and statistics. Every module here imports numpy and nothing else
(neither MuJoCo nor Rerun); a test checks the subpackage as a whole."""
