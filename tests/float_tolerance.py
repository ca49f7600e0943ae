"""How far a float32 result may move between CPUs, for the tests that compare with data saved elsewhere.

The same float32 code rounds differently on different CPUs: MKL and oneDNN pick their kernels by
instruction set (SSE, AVX2, AVX-512, AMX), and each kernel sums a matmul's terms in its own order. A dot
product of n terms computed in two orders differs by at most about ``n * 2**-24 * sum(|w_i x_i|)``, so a
policy's action (a tanh of such sums, in [-1, 1]) can move by a few units in the last place. The tolerance
below is ``ACTION_ATOL = 1e-6``: eight float32 ulps of 1.0, or about 100 ulps of the small actions these
tests store. Observed between an Intel AVX-512 and an AMD AVX2 machine: 7.5e-8; between MKL's default
path and ``MKL_CBWR=COMPATIBLE`` (plain SSE2) on one machine: the same order; the exact (float64) value
lies within 6e-8 of the stored one. ``tests/test_stored_data.py`` reruns every ``stored_data`` test on
another matmul path to show that the tolerance holds.

A stored comparison may not be looser than this without a reason: a real change to the maths moves an
action by far more (a single gradient step of the release model's training moves them by ~1e-2).
"""

ACTION_ATOL = 1e-6
