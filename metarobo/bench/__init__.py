"""Benchmarks behind ``metarobo bench``; they measure and return numbers (or write reports into an
output folder), never timed tests:

* :mod:`metarobo.bench.speed`: cost per effect, forward and gradient time of the speed scene;
* :mod:`metarobo.bench.accuracy`: work-precision report of every solver (isolated cases);
* :mod:`metarobo.bench.scaling`: cost against grid and batch size;
* :mod:`metarobo.bench.memory`: gradient memory, autograd vs checkpoint vs adjoint;
* :mod:`metarobo.bench.walker`: the walker's runs, native Verlet operator vs the torch path.

The walker env's steps per second (``metarobo bench env``) are measured in ``envs/bench.py``: the
env is an application over the library, which does not import it.
"""
