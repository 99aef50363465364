"""Thin-shell model of the skin, patches and jamming bars on the skin's surface mesh.

``membrane``  plane-stress neo-Hookean membrane energy per triangle;
``bending``   discrete second fundamental form (mid-edge normals) and Koiter bending;
``laminate``  layer stacks -> membrane layers, bending rigidity about the neutral surface,
              jamming bars as stiffeners along their axis;
``foundation`` springs through the layers between the shell and a held face under it;
``model``     the assembled energy, gradient and Hessian on a mesh;
``solver``    Newton with line search and continuation along the load path;
``scenes``    the paper's square sample and the robot's shoulder skin as shell scenes.

The element loops of ``bending`` and ``membrane`` are compiled by numba at their first call and
cached beside their sources; ``compile_kernels`` (run by ``make setup``) does that once.
"""


def compile_kernels() -> None:
    """Compile (or load from numba's cache) every element loop of the shell, by one energy,
    gradient and Hessian (exact and projected) and the principal stresses on the small square
    scene with a bar jammed."""
    from . import membrane
    from .model import ShellModel
    from .scenes import material, square_scene

    scene = square_scene(0.02, bars=True, held="skin_disc")
    model = ShellModel(
        scene.nodes_m, scene.faces, material(scene, [-40e3, 0.0][: len(scene.bar_names)]), scene.hinge_faces
    )
    y = model.rest_state
    model.energy(y)
    model.gradient_hessian(y)
    model.gradient_hessian(y, project=True)
    membrane.principal_stresses(scene.nodes_m, scene.faces, model.dm_inv, 1.0, 9.0)
