"""slipgen benchmarks: `python -m benchmarks [--quick] [--update-readme]`."""
