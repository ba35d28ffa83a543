# sim_node with free-running cameras, as on a robot: camera k's frames are captured this long
# before each step's time (stamped and drawn then), four phases a quarter of the 30-Hz period
# apart.  `cbc launch ... --params sim=config/free_running_cameras.yaml`.
/**:
  ros__parameters:
    camera_delays_s: [0.025, 0.01667, 0.00833, 0.0]
