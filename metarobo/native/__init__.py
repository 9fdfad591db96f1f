"""The native CPU backend: one C++ header per effect in ``metarobo/csrc`` (energy gradients and force
laws templated on the scalar: plain numbers for forces, dual numbers for the adjoint's Hessian-vector
products), over which

* :mod:`metarobo.native.build` compiles and loads the library (and switches the backend on or off);
* :mod:`metarobo.native.layout` reads the parameter layout from C++ and fills it by name from what
  each effect declares (``Term.native_params``);
* :mod:`metarobo.native.verlet` runs velocity Verlet and its discrete adjoint as single operators, and
  says why a scene is not covered (:func:`~metarobo.native.verlet.unsupported`);
* :mod:`metarobo.native.pair` gives the torch backend batched hinge and contact kernels.

The torch definitions in :mod:`metarobo.effects` are the reference (and the CUDA path);
tests/test_native_parity.py holds every registered effect's native code to them.
"""
