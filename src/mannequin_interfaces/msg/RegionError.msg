# Shape error of one body region (scan or prediction against the target).
string region            # neck | shoulder | chest | back | upper_arm | all
uint32 point_count       # number of sample points that fell in the region
float64 mean_m           # mean point-to-surface distance [m]
float64 rms_m            # root mean square distance [m]
float64 p95_m            # 95th percentile distance [m]
float64 max_m            # maximum distance (one-sided Hausdorff) [m]
