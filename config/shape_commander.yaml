# shape_commander: orchestrates a trial (/imitate, /plan, /estop). Values here are the node's
# defaults (the node reads this file itself when started without a parameter file).
# Units SI: metres, radians, pascals, seconds.
# `ros2 param set /shape_commander <name> <value>` takes effect from the next plan, stage or round;
# a value out of range is refused with the reason; model.*, planner.refine_fidelity,
# planner.shell_fidelity and plan_queue_depth are read-only (fixed when the node starts).
shape_commander:
  ros__parameters:
    # --- planner (mannequin.planning.planner.LsqOptions) --------------------------------
    planner.method: lsq                 # lsq | per_patch (paper eq. 11)
    planner.refine_fidelity: laplacian  # predictor level that refines a plan: laplacian | fem_pass | coupled (time against achieved error: bench_planning --fidelity)
    planner.icp_iterations: 6
    planner.refine_iterations: 2
    planner.point_to_point_weight: 0.0   # closest-point term biases bumps; point-to-plane converges in ~5 iterations
    planner.regularisation: 1.0e-9
    planner.huber_m: 1.0                # 1 m = plain least squares (lowest p95 on population bodies)
    planner.bar_candidates: [vented, jammed]  # uniform bar configurations planned (the per-bar search starts from vented)
    planner.bar_search: greedy          # greedy: after the all-vented plan, jam bars one at a time, each kept only if the
                                        # predicted p95 drops by bar_search_min_gain_m | uniform: bar_candidates only
    planner.bar_search_patches: 6       # a round tries the bars of the worst patches (by their residual), this many
    planner.bar_search_budget: 40       # predictions the search may use in all (a candidate 2, a round's control 1)
    planner.bar_search_min_gain_m: 5.0e-5  # [m] a bar must lower the predicted p95 by more than this (on a population
                                        # body at fem_pass the kept mirror pairs bought 0.08 and 0.16 mm: jamming costs
                                        # a valve, so small gains count; below ~1e-8 m is rounding)
    planner.bar_search_pressure_pa: -80000.0  # [Pa] gauge pressure of a bar the search jams
    planner.bar_search_resolve: 1       # defect-corrected joint re-solves per candidate (0: re-predicted at the same joints)
    planner.bar_search_rank: p95        # p95 | mean of a patch's skin -> target distances ranks the patches
    planner.bar_search_mirror: true     # jam a bar together with its mirror bar (y -> -y): robot and bodies are nearly
                                        # symmetric, the worst patches come in mirror pairs, one side alone barely moves the p95
    planner.align_rounds: 3             # rigid target-to-skin alignments (the target's pose is free; 0 = fixed)
    planner.align_pose: least_squares   # least_squares: point-to-point ICP of every skin vertex | robust: as the evaluator registers a scan
    planner.per_patch_candidate: true   # also predict the paper's per-patch plan and keep the better one
    planner.shell_fidelity: fem_pass    # shell level whose state the shell steps linearise and judge by: fem_pass | coupled | reference
    planner.shell_steps: 6              # Gauss-Newton steps on the shell (its own tangent) after the plan, ~3 shell solves each; 0: none
    planner.shell_step_m: 0.005         # [m] trust region per joint of a shell step (halved after one that did not help)
    planner.polish_steps: 4             # Gauss-Newton polish of the best plan (~25 predictions a step: cheap at laplacian, ~20 s a step at fem_pass)
    planner.max_median_distance_m: 0.08 # refuse targets farther than this from the robot (other frame/units)
    predict.fidelity: ""                # level asked of /deformation/predict in the predict stage ("" = by its tolerance)
    # --- robot model the planner uses (physics Predictor; 0 / "" = config/deformation_predictor.yaml)
    model.scene: ""
    model.resolution_m: 0.0
    # --- imitable ranges [m], shoulder_slope [rad] ------------------------------------------
    # The checks (measurement targets, the plan's out-of-range warning) use THIS robot's ranges,
    # derived from its rest skin, limits and predicted shapes: config/imitable_ranges.yaml
    # (`mannequin coverage --derive`; the paper's Table I beside them there and in
    # `mannequin coverage`). One can be overridden here, e.g.
    # imitable_ranges.shoulder_width: [0.40, 0.55]
    # --- stage timeouts [s] (assumptions) -------------------------------------------------
    server_wait_s: 5.0                  # how long to wait for a driver/service to appear
    platforms_timeout_s: 30.0
    actuators_timeout_s: 20.0
    jamming_timeout_s: 10.0
    settle_s: 0.5                       # extra wait after motion and jamming before scanning
    scan_timeout_s: 60.0
    evaluate_timeout_s: 120.0
    predict_timeout_s: 120.0
    move_tolerance_m: 0.0               # 0 = the drivers' defaults
    # --- scan ----------------------------------------------------------------------------
    scan.spacing_m: 0.002               # coarser than the scanner's 0.5 mm: evaluation speed
    scan.noise_m: -1.0                  # <0 = scanner default
    scan.random_pose: true
    # --- closed loop (mannequin.planning.closed_loop.LoopOptions): after the plan's round, corrections
    # from the registered scan until the scan agrees. The goal's max_rounds / p95_tolerance_m override
    # the first two (0 = these).
    loop.max_rounds: 4                  # scan rounds at most, the plan's (open loop) included; 1 = open loop
    loop.tolerance_m: 0.004             # stop once an achieved p95 is at or below this [m]
    loop.min_improvement_m: 0.0003      # a round improves when it lowers the best achieved p95 by this [m]
    loop.patience: 2                    # stop after this many rounds in a row without improvement
    loop.max_step_m: 0.005              # trust region per joint and correction [m], halved after a round without improvement
    loop.jacobian: tangent              # linear (the predictor's linear response) | tangent (the shell linearised at the plan) | a fidelity level (finite differences at the plan, 29 predictions)
    loop.jacobian_fidelity: fem_pass    # shell level whose state the tangent linearises: fem_pass | coupled | reference
    loop.damping: 1.0e-9                # least-motion weight of the correction solve
    loop.gain: 1.0                      # fraction of the solved correction sent
    loop.broyden: true                  # rank-one Jacobian update from each round's measured (dq, ds)
    loop.correct_on: scan               # points a correction fits: scan (the scan's own, the evaluation's measure) | vertices (the measured skin's)
    loop.measure_max_offset_m: 0.02     # skin vertices farther from the scan are not measured [m]
    loop.measure_max_gap_m: 0.004       # a measured skin point needs a scan point within this [m]
    # --- trial files (target, scan, heat map) -----------------------------------------------
    trial_root: ~/mannequin_trials/commander
    recorder_flush_wait_s: 0.5          # wait before /recorder/stop so the last messages land in the bag
