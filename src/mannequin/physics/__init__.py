"""Skin deformation prediction (paper §III), free of ROS.

- ``materials``   constants (mu, bar E, n^2 rule), eq. 2 fit ``fit_shear_modulus``
- ``neohookean``  vectorised neo-Hookean energy, forces, sparse Hessian (linear and quadratic tets)
- ``newton``      ``solve_static``: Newton, inversion-safe line search, load stepping
- ``laplacian``   ``LaplacianDeformer``: eq. 12-13 with rotated deltas, factorised once
- ``scene``       ``Scene`` arrays; ``square_scene`` (paper §II.C), ``shoulder_like_scene``
- ``skin_scene``  ``scene_from_skin`` (geometry.skin.Skin + geometry.robot description)
- ``quadratic``   ``quadratic_scene``: the same scene with 10-node tets (element order 2)
- ``coupled``     ``CoupledSolver``: Laplacian start, skin/patch iteration, monolithic solve
- ``predictor``   ``Predictor.predict`` with fidelity levels -> ``Prediction``
"""
