# All neighbours an observer currently tracks.

std_msgs/Header header               # frame_id: robot_<i>/base_link
Neighbor[] neighbors
