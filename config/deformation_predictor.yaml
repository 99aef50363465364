# deformation_predictor: Laplacian + neo-Hookean FEM skin shape prediction as a service.
# Lengths in metres, pressures in pascals. Fidelity levels, cheapest first:
# laplacian | fem_pass | coupled | reference. A request's tolerance_m picks the cheapest level
# whose expected_error_*_m (Hausdorff to the reference, measured by `make bench` physics) meets it.
deformation_predictor:
  ros__parameters:
    scene: skin                     # skin (the robot's shoulder skin) | square (paper's 100 mm sample) | shoulder_like (27-patch stand-in)
    skin_resolution: coarse         # scene skin: geometry.skin resolution of the standard mesh
    reference_skin_resolution: standard
    skin_layers: 1                  # skin elements through its 1.5 mm thickness, standard mesh: 1 and 2 agree to 0.2 mm
                                    # (Hausdorff to the reference) and 1 takes 0.6 of the time (make bench physics_fidelity_skin.csv)
    reference_skin_layers: 2
    element_order: 1                # 1 linear tets | 2 quadratic (10-node) tets on the same mesh: they bend without
                                    # shear locking (a 10 mm-cell cantilever: 97% of the beam deflection, linear 2%), but on
                                    # the skin none of the 3 bench commands converges in 60 Newton iterations (83-164 s),
                                    # and the answers (other equilibria: 22 mm apart with 1 or 6 load steps) are 15-22 mm
                                    # from the reference (make bench physics_fidelity_skin.csv, coarse-P2)
    reference_element_order: 1
    resolution_m: 0.016             # in-plane element size of the standard mesh [m]
    reference_resolution_m: 0.012   # element size of the reference mesh [m]
    default_tolerance_m: 0.013      # used when a request says tolerance_m = 0 [m] (picks fem_pass on the skin)
    coupling_tolerance_m: 0.0001    # skin/patch iteration stops below this surface change [m]
    max_couplings: 30               # skin/patch iteration limit
    coupled_method: monolithic      # coupled level: monolithic (glued layers, one Newton solve: the converged limit of the paper's III.B-C iteration, 20x faster on the skin) | partitioned (the iteration itself; did not converge in 30 rounds on the skin)
    newton_tol: 1.0e-6              # relative force residual of the FEM sub-solves
    reference_newton_tol: 1.0e-9    # relative force residual of the reference solve
    newton_max_iter: 60             # Newton iteration limit per solve
    sub_iterations: 3               # Newton iterations per patch / skin sub-solve in the coupling loop
    monolithic_load_steps: 1        # load increments of the monolithic solve (halved where a step would invert)
    fem_pass_newton_iterations: 5   # fem_pass (with coupled_method monolithic): the first 5 Newton iterations of the
                                    # monolithic solve; on the skin they end 0.01-0.03 mm median, 2-8 mm at most from its
                                    # answer, and as far from the reference, in half the time
    chord_below: 0.01               # below this residual, Newton steps reuse the last factorised stiffness (0: never)
    warm_start_max_m: 0.002         # coupled: start from a cached converged state within 2 mm in every joint (same bar
                                    # pressures): 3-5 Newton iterations instead of 11-18; where the skin has several
                                    # equilibria the answer can depend on the call history (0 = off, reproducible)
    warm_start_cache: 8             # converged coupled states kept for warm starts
    lambda_over_mu: 20.0            # Lame lambda / mu of the silicones (nu = 0.476; moderate, against locking)
    laplacian_weight: 100.0         # weight of the patch constraints in the Laplacian least squares
    asap_iterations: 1              # rotation-fit / solve alternations of the Laplacian stage: on the coarse skin every
                                    # surface vertex lies on a patch (translated by its actuator), so 1 alternation equals 8
                                    # to 1 um (make bench physics_laplacian_asap.csv); the standard skin's strip midpoints differ
    # Calibrated Hausdorff error of each level against the reference [m]: the maximum over the
    # three skin commands of `make bench` physics (every stroke +5 mm with the platforms out
    # 20 mm; two seeded random commands with alternate bars fully jammed), coarse skin with one
    # skin layer (22,809 tets) against the standard skin (one midpoint subdivision of it: same
    # rest surface, same patches and 6 mm gap strips; two skin layers, 135,336 tets) solved to
    # convergence. Coupled: 9.7 / 12.1 / 11.7 mm (two skin layers on the coarse skin: 9.5 / 12.0 /
    # 11.6 mm), while the same vertices differ by ~0.7 mm median and 2.6-3.9 mm p95: the maximum
    # sits on a few patches (the lowest on the back, far lobes of the large side patches).
    # fem_pass (5 Newton iterations of the monolithic solve): 10.7 / 12.0 / 11.7 mm, so on this
    # mesh converging further buys nothing the reference can see. Laplacian: 32.6 / 21.6 / 29.0 mm.
    # The reference is itself not converged: against the fine skin (two subdivisions, 30,812
    # vertices, 136-184 s a solve) the standard skin is 6.9-11.6 mm off (make bench
    # physics_refinement_skin.csv). On the paper's square sample (scene: square, 5 mm vs 2.5 mm):
    # laplacian 0.0105, fem_pass 0.0090 (partitioned), coupled 0.00078.
    expected_error_laplacian_m: 0.0326
    expected_error_fem_pass_m: 0.0121
    expected_error_coupled_m: 0.0121
    # Median wall time per prediction of each level on the same three commands (2-core machine,
    # make bench): the choice takes the least time among the levels meeting a tolerance, so on
    # the skin a tolerance of 12 mm or more gets fem_pass (0.75 s). 0 = unknown.
    # The coupled time is the monolithic solve's from cold (1.2-2.7 s; a warm start takes 0.2-0.4
    # s): set it anew (or 0) with coupled_method partitioned or other skin_layers / element_order.
    expected_time_laplacian_s: 0.007
    expected_time_fem_pass_s: 0.75
    expected_time_coupled_s: 1.49
    expected_time_reference_s: 21.0
    stroke_min_m: 0.0               # actuator stroke range [m] (paper: 0-20 mm)
    stroke_max_m: 0.020
    platform_min_m: 0.0             # platform travel [m] (assumption: 0-70 mm outward each side)
    platform_max_m: 0.070
    pressure_min_pa: -80000.0       # jamming gauge pressure range [Pa]
    pressure_max_pa: 0.0
    frame_id: mannequin_base        # frame of the predicted skin (mesh and marker)
    marker_color_rgba: [0.95, 0.75, 0.6, 0.9]
