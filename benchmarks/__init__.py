"""Benchmarks: each bench_<topic>.py has a main() printing 'name: value unit (ratio X vs baseline)'."""
