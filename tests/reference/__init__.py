"""Test-side code the product does not run: plain numpy references of the compiled kernels (the tests
compare the product's fast paths to them) and the seeded synthetic city they are checked on (also used
by ``benchmarks/radio.py``)."""
