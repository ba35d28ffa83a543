/**:
  ros__parameters:
    real_time_factor: 1.0
    lockstep_timeout_s: 10.0
    startup_wait_s: 8.0
    render_noise_std: 2.0
    render_randomize: false
    # lockstep: start only when each follower's chain is connected end to end
    lockstep_ready_topics: ["camera_0/image_raw", "panorama", "panorama_stamps", "attention_input", "detections",
                            "selected", "neighbors", "cmd_vel"]
