# scan_evaluator: align a scan to a target (FPFH + RANSAC, then robust point-to-plane ICP)
# and measure the shape error (point-to-surface Hausdorff, mean, RMS, p95, per region).
# Lengths in metres. 0 for a length means "automatic" as noted.
scan_evaluator:
  ros__parameters:
    # --- registration (mannequin.registration.align.RegistrationConfig) ---
    voxel_m: 0.0                  # coarse voxel for features/RANSAC; 0 = target bbox diagonal / voxel_divisions
    voxel_divisions: 45.0         # fidelity knob of the automatic voxel (more = finer, slower)
    fine_voxel_m: 0.0             # voxel of the final ICP; 0 = voxel_m / 4
    normal_radius_factor: 2.5     # normal estimation radius / voxel
    feature_radius_factor: 5.0    # FPFH radius / voxel
    feature_max_nn: 100           # neighbours per FPFH histogram
    ransac_distance_factor: 1.5   # RANSAC inlier distance / voxel
    ransac_max_iterations: 100000
    ransac_confidence: 0.999
    global_restarts: 3            # at most this many RANSAC runs; the best after a coarse ICP wins
    early_accept_fitness: 0.97    # a candidate this good ends the global search (> 1: run all restarts)
    accept_good_init: false       # let an already good initial pose skip the global search
    icp_iterations: 30            # per ICP scale
    icp_scales: [2.0, 1.0, 0.5]   # ICP max correspondence distance / voxel_m, coarse to fine
    robust_kernel: tukey          # tukey | huber | none (Tukey: outliers and missing parts stop pulling)
    max_fine_points: 5000         # scan points in the final ICP (random subset of the fine voxels)
    fitness_distance_m: 0.0       # inlier distance of fitness / RMSE; 0 = last ICP scale distance
    # Trust judges the fit: a scan of the same shape gives fitness 1.0, RMSE ~0.07 mm; a real
    # shape error lowers both (synthetic shoulder scaled 2 %: p95 5.5 mm, fitness 0.999, RMSE
    # 2.7 mm, trusted; scaled 3 %: p95 9 mm, fitness 0.85, not trusted). Wrong local minima of
    # plain ICP scored fitness <= 0.81 here. Loosen both for targets far from the robot's reach.
    trust_min_fitness: 0.9        # trusted only with at least this fraction of scan points as inliers
    trust_max_inlier_rmse_m: 0.003  # ... and an inlier RMS distance to the target below this [m]
    seed: 0                       # RANSAC / subsampling seed (results are reproducible)
    # --- node ---
    frame_id: mannequin_base      # frame of the target and of /scan/error_cloud
    error_cloud_max_points: 200000  # points published on /scan/error_cloud (random subset; 0 = all)
    error_color_max_m: 0.005      # distance drawn red in the error cloud and heat map [m]; 0 = 99th percentile
    target_cache_size: 4          # prepared targets kept for repeated requests (same file / mesh)
    skin_topic: /deformation/skin # Marker (TRIANGLE_LIST) of the current skin: the target when a request gives none
    region_source: auto           # auto: <target>.regions.npy beside a target file, else garment landmarks | landmarks | none
