# One scan round of an /imitate trial: the commands sent, the error predicted for them and
# the error the scan showed. Round 1 is the plan (open loop); later rounds are corrections
# from the scan (closed loop, mannequin.planning.closed_loop).
uint32 round                     # 1-based
float64[] joint_positions        # commanded [m], in the order of the result's joint_names
float64[] bar_pressure_pa        # commanded [Pa], in the order of the result's bar_names
float64 predicted_p95_m          # p95 predicted for these commands before moving [m]
float64 achieved_mean_m          # scan -> target, after registration [m]
float64 achieved_p95_m           # [m]
float64 achieved_max_m           # [m]
float64 achieved_hausdorff_m     # symmetric Hausdorff distance scan <-> target [m]
RegionError[] achieved_regions   # per region (scan -> target)
float64 measured_fraction        # fraction of the skin vertices the scan measured (0..1)
float64 time_s                   # wall time of the round: correction, motion, settle, scan, evaluation [s]
string scan_path                 # the round's scan file
