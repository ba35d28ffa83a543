# Planar state of one robot, world frame (REP 105 "map"/"world": x east, y north, z up).

uint32 robot_id
float64 x_m
float64 y_m
float64 yaw_rad                      # heading of robot_<i>/base_link x axis, counter-clockwise from world x
float64 vx_mps                       # velocity in the world frame
float64 vy_mps
float64 omega_radps                  # yaw rate
int32 group                          # scenario group (two_groups: 1 = group I, 2 = group II); 0 = none
