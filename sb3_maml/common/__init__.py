"""What every meta-algorithm shares: the base class, the policy, sampling, the batch, baselines, the inner
loop, derivatives, data parallelism, saving, evaluation and callbacks. Imports nothing from an algorithm's
folder and no env package."""
