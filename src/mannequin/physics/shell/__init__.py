"""Thin-shell model of the skin, patches and jamming bars on the skin's surface mesh.

``membrane``  plane-stress neo-Hookean membrane energy per triangle;
``bending``   discrete second fundamental form (mid-edge normals) and Koiter bending;
``laminate``  layer stacks -> membrane layers, bending rigidity about the neutral surface,
              jamming bars as stiffeners along their axis;
``model``     the assembled energy, gradient and Hessian on a mesh;
``solver``    Newton with line search and continuation along the load path;
``scenes``    the paper's square sample and the robot's shoulder skin as shell scenes.
"""
