# deformation_predictor: Laplacian + thin-shell neo-Hookean skin shape prediction as a service.
# Lengths in metres, pressures in pascals. Fidelity levels, cheapest first:
# laplacian | fem_pass | coupled | reference. A request's tolerance_m picks the cheapest level
# whose expected_error_*_m (Hausdorff to the reference, measured by `make bench` physics) meets it.
deformation_predictor:
  ros__parameters:
    scene: skin                     # skin (the robot's shoulder skin) | square (paper's 100 mm sample, Fig. 5d setup) | shoulder_like (tet stand-in)
    model: shell                    # shell (laminate on the skin's surface mesh) | tet (tetrahedra: locks in bending, kept as the contrast)
    skin_resolution: coarse         # geometry.skin resolution of the standard mesh (scene skin)
    reference_skin_resolution: standard
    skin_layers: 1                  # model tet only: skin elements through its thickness
    reference_skin_layers: 2        # model tet only
    element_order: 1                # model tet only: 1 linear | 2 quadratic tetrahedra
    reference_element_order: 1      # model tet only
    resolution_m: 0.005             # element size of the square / stand-in scenes [m]
    reference_resolution_m: 0.0025  # element size of their reference mesh [m]
    default_tolerance_m: 0.013      # used when a request says tolerance_m = 0 [m]
    coupling_tolerance_m: 0.0001    # model tet, partitioned: skin/patch iteration stops below this surface change [m]
    max_couplings: 30               # model tet, partitioned: skin/patch iteration limit
    coupled_method: monolithic      # model tet: monolithic | partitioned
    newton_tol: 1.0e-6              # relative force residual of a converged solve
    reference_newton_tol: 1.0e-9    # relative force residual of the reference solve
    newton_max_iter: 80             # Newton iteration limit per solve (per load step on a path)
    sub_iterations: 3               # model tet, partitioned: Newton iterations per sub-solve
    monolithic_load_steps: 1        # model tet: load increments of the monolithic solve
    fem_pass_newton_iterations: 5   # fem_pass: Newton iterations from the Laplacian start
    chord_below: 0.01               # model tet: below this residual Newton reuses the factorised stiffness
    step_max_m: 0.005               # shell: largest joint change per load step along the robot's path [m]
    jump_tol_m: 0.003               # shell: a vertex moving this far beyond the rods in a step is checked for a jump [m]
    warm_start_max_m: 0.002         # coupled: continue from a cached converged state within this distance (0: always cold)
    warm_start_cache: 8             # converged coupled states kept
    lambda_over_mu: 50.0            # Lame lambda / mu of the silicones (nu = 0.49: nearly incompressible, paper)
    laplacian_weight: 100.0         # weight of the patch constraints in the Laplacian least squares
    asap_iterations: 1              # rotation-fit / solve alternations of the Laplacian stage
    # calibration on the shell, coarse skin, the bench's push command (every stroke +5 mm, platforms
    # +20 mm; measured in this session): Hausdorff to the converged coarse solve [m], CPU time [s]
    expected_error_laplacian_m: 0.053
    expected_error_fem_pass_m: 0.038
    expected_error_coupled_m: 0.010    # not measured against the reference mesh yet (bench_shell --sections skin)
    expected_time_laplacian_s: 0.01
    expected_time_fem_pass_s: 3.0
    expected_time_coupled_s: 22.0
    expected_time_reference_s: 0.0     # 0 = unknown: the level order decides
    stroke_min_m: 0.0               # actuator stroke range [m] (paper: 0-20 mm)
    stroke_max_m: 0.020
    platform_min_m: 0.0             # platform travel [m] (robot.yaml's stepper travel narrows it)
    platform_max_m: 0.069
    pressure_min_pa: -80000.0       # jamming gauge pressure range [Pa]
    pressure_max_pa: 0.0
    frame_id: mannequin_base        # frame of the predicted skin (mesh and marker)
    marker_color_rgba: [0.95, 0.75, 0.6, 0.9]
