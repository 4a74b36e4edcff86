"""How good a detector is: metrics, the test split, the ood sets, latency profiling."""
