"""facelab's benchmarks: `make bench` (python -m benchmarks) runs them and prints a table."""
