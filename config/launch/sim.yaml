/**:
  ros__parameters:
    real_time_factor: 1.0
    lockstep_timeout_s: 10.0
    startup_wait_s: 8.0
    render_noise_std: 2.0
    render_randomize: false
