# One tracked neighbour, as estimated by the observer's PLKF.
#
# Frame: observer body frame robot_<i>/base_link (x forward, y left, z up),
# at header.stamp. Velocity is the neighbour's velocity relative to the
# observer, expressed in the observer's body frame.

std_msgs/Header header
uint32 track_id                      # stable while the track lives; never reused by the same estimator
geometry_msgs/Point position         # m
geometry_msgs/Vector3 velocity       # m/s
float64[36] covariance               # row-major 6x6 over [px py pz vx vy vz] in m^2, m^2/s, m^2/s^2
float32 attention                    # attention score of the last associated detection, [0, 1]
float32 time_since_update_s          # s since the last associated measurement (0 = measured now)
