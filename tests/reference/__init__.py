"""Test-side code the product does not run.

- Independent references of the compiled kernels, which the tests compare the product's fast paths to: the DSM
  line of sight (``los``), the antenna pattern in angle form (``antenna``), the top-m link association
  (``links``); the clearance check under a UAV's move is compared to a numpy form in ``tests/envs``.
- ``synthetic_city``: the seeded Manhattan city they are checked on (also used by ``benchmarks/radio.py``).
- ``synthetic_run``: deterministic synthetic recorded runs, ticks and a static scene, for ``tests/record`` and
  ``benchmarks/recording_cost.py``.
"""
