"""The run modes behind `followme demo`, `replay` and `fly`, and the closed loop against the simulated world
(simrun) that the demo and the benchmarks share."""
