# stair_detector effective configuration (metres, degrees)
method: default  # default: this package's detector; thesis: the 2016 thesis pipeline
min_points: 100  # a cloud with fewer finite points is refused as near-empty
seed: 0  # seed of every random choice (RANSAC)
preprocess:
  min_range_m: 0.3  # points closer to the sensor are dropped (robot body)
  max_range_m: 12.0  # points farther from the sensor are dropped
  voxel_leaf_m: 0.02  # voxel grid leaf; 0 disables down-sampling
  normal_radius_m: 0.12  # neighbourhood radius for surface normals
  normal_max_nn: 12  # at most this many neighbours for a normal
floor:
  ransac_iterations: 200  # RANSAC iterations for the floor plane (its points are pre-selected by height; the thesis ran 1000 on the whole cloud)
  ransac_distance_m: 0.02  # RANSAC inlier distance for the floor plane
  horizontal_tolerance_deg: 12.0  # a surface is horizontal within this angle of up
  max_sensor_tilt_deg: 45.0  # when up is estimated, prefer the candidate within this angle of the frame's +z; 90 or more: any orientation (camera frames), up's sign putting the surfaces below the sensor
  min_points: 30  # a floor needs at least this many points
  sensor_height_m: 0.0  # height of the cloud frame's origin above the floor the robot stands on, along up, when known (a fixed mount: the tf from base_footprint); the floor is then taken there even when none of it is in view. 0: unknown, the floor is the level seen nearest the sensor. Not used while the robot is tilted by slope_min_deg or more
stairs:
  rise_min_m: 0.08  # smallest accepted step rise
  rise_max_m: 0.25  # largest accepted step rise
  run_min_m: 0.18  # smallest accepted tread depth (run)
  run_max_m: 0.45  # largest accepted tread depth (run)
  slope_min_deg: 15.0  # smallest accepted flight slope atan(rise/run)
  slope_max_deg: 50.0  # largest accepted flight slope
  min_steps: 2  # fewer visible steps than this is not a staircase (a curb is one)
  min_width_m: 0.5  # narrower flights are rejected (building codes ask 0.8 m and more)
  max_height_m: 4.0  # stair points are searched up to this height above the floor
  vertical_tolerance_deg: 20.0  # a surface is vertical (a riser) within this angle
  level_tolerance_m: 0.03  # points within this height of a tread level belong to it
  min_step_points: 8  # a step is seen when its tread and riser hold this many points
  max_rise_deviation_m: 0.04  # each step's rise may differ from the mean by this much
  max_run_deviation_m: 0.1  # each step's run may differ from the mean by this much; two runs about one nosing measured off, by 1.5 times this if they sum to two runs
  min_confidence: 0.3  # flights fitted with less confidence are not reported
railing:
  enabled: true  # search for railings beside each flight
  height_min_m: 0.6  # lowest rail height above the nosing line
  height_max_m: 1.2  # highest rail height above the nosing line
  side_margin_m: 0.3  # search this far outside each edge (thesis: width/2 + 0.25)
  side_inset_m: 0.1  # and this far inside each edge
  min_points: 10  # a railing needs this many returns (posts and rail together)
  min_length_fraction: 0.4  # a railing runs along at least this fraction of the flight's length
  min_length_m: 0.35  # or along this length, when shorter (a long flight is seen in part)
  post_min_height_m: 0.2  # without a rail in sight, two posts rising this much make a railing (or one seen well)
  max_wall_fraction: 0.3  # more returns than this fraction above rail height means a wall, not a rail
thesis:
  voxel_leaf_m: 0.01  # VoxelGrid leaf
  floor_z_min_m: -5.0  # PassThrough on z for the floor: lower limit
  floor_z_max_m: -0.5  # PassThrough on z for the floor: upper limit
  ransac_iterations: 1000  # RANSAC iterations for planes
  ransac_distance_m: 0.01  # RANSAC distance for planes
  remaining_fraction: 0.3  # segment planes while this fraction of the cloud remains
  plane_angle_min_deg: 15.0  # a stair plane is at least this steep
  plane_angle_max_deg: 45.0  # and at most this steep
  sor_mean_k: 50  # StatisticalOutlierRemoval meanK
  sor_stddev: 1.0  # StatisticalOutlierRemoval stddev multiplier
  line_eps_deg: 10.0  # PARALLEL_LINE angle tolerance to the z axis
  line_distance_m: 0.01  # PARALLEL_LINE RANSAC distance
  max_planes: 50  # safety bound on the plane loop (the thesis had none)
  railing_y_min_m: -1.0  # railing box: y lower limit (Ograda.cpp)
  railing_y_max_m: -0.25  # railing box: y upper limit
  railing_x_min_m: 0.0  # railing box: x lower limit
  railing_x_max_m: 100.0  # railing box: x upper limit
  railing_plane_iterations: 100  # RANSAC iterations for plane removal
  railing_plane_distance_m: 0.05  # RANSAC distance for plane removal
  railing_cluster_tolerance_m: 1.0  # Euclidean cluster tolerance
  railing_cluster_min_points: 100  # smallest railing cluster
  railing_cluster_max_points: 25000  # largest railing cluster
