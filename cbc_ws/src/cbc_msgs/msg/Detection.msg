# One robot detected in the omnidirectional panorama of the observing robot.
#
# Frames (REP 103): the bearing is expressed in the observer's body frame
# robot_<i>/base_link: x forward, y left, z up.
# Pixels: panorama image coordinates, u to the right, v down, origin at the
# top-left pixel corner; u grows with decreasing body yaw (the panorama is
# unrolled clockwise seen from above, starting at the panorama's left seam).

# stamp: when the camera frame the box lies in was captured (detector_node, from the
# stitcher's cbc_msgs/CameraStamps), else the panorama's; zero means the DetectionArray's stamp.
# frame_id: robot_<i>/base_link
std_msgs/Header header

# Axis-aligned bounding box in panorama pixels (may extend past the seam by the
# panorama's wrap columns).
float32 u_min_px
float32 v_min_px
float32 u_max_px
float32 v_max_px

float32 score                   # detector confidence, [0, 1]

# Unit vector from the observer's camera centre toward the detected robot's
# centre, body frame, dimensionless (|bearing| = 1).
geometry_msgs/Vector3 bearing

# Angle (rad) subtended by the detected robot's physical diameter, measured
# horizontally on the panorama cylinder from the box width. With a known
# diameter l the range is about l / field_angle_rad (the PLKF measurement).
float32 field_angle_rad

# Visual attention over the box, [0, 1]; -1 when not scored yet (detector output).
float32 attention
