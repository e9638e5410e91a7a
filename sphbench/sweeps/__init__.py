"""Many runs: the local and distributed executor, the matrix, stress maps over config axes, step benchmarks."""
