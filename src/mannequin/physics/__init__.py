"""Skin deformation prediction (paper §III), free of ROS.

- ``materials``   constants (mu, bar E, n^2 rule, ``bar_stiffness``), eq. 2 fit ``fit_shear_modulus``
- ``laplacian``   ``LaplacianDeformer``: eq. 12-13 with rotated deltas, factorised once
- ``shell``       the predictor's model: skin, patches and bars as a thin-shell laminate on the
                  skin's surface mesh (membrane + mid-edge bending, bars as stiffeners), Newton with
                  line search and continuation along the load path
- ``predictor``   ``Predictor.predict`` with fidelity levels -> ``Prediction``
- ``linsolve``    sparse Cholesky (pattern analysed once)
- tetrahedral model (``model: tet``): ``neohookean``, ``newton``, ``scene``, ``skin_scene``,
  ``quadratic``, ``coupled``; 1-1.5 mm layers meshed with 5-16 mm tets lock in bending, so it is
  kept as the measured contrast (bench_physics) and for the ``shoulder_like`` stand-in
"""
