# All robots detected in one panorama frame of one observer.

std_msgs/Header header                   # frame_id: robot_<i>/base_link
builtin_interfaces/Time panorama_stamp   # stamp of the panorama the detections came from
uint32 panorama_width_px                 # panorama size the boxes refer to
uint32 panorama_height_px
Detection[] detections
