"""Benchmarks behind `pbvs bench NAME`, one module each (`add_arguments`, `run`)."""
