/**:
  ros__parameters:
    max_frame_age_s: 0.2
    wait_s: 0.05
