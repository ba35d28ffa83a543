# When each camera frame of one panorama was captured (stitcher_node, topic `panorama_stamps`).
#
# Free-running cameras expose their frames at different times, up to one frame period
# apart, and the panorama carries only the newest frame's stamp.  With these stamps the
# detector stamps each detection with the capture time of the camera its box lies in, and
# the estimator turns its bearing by the observer's rotation since then.

std_msgs/Header header                     # stamp: the panorama's (the newest frame's); frame_id: robot_<i>/base_link
builtin_interfaces/Time[] camera_stamps    # one per camera, in the camera YAML's order
