/**:
  ros__parameters:
    rate_hz: 30.0
    max_speed_mps: 0.2
    max_omega_radps: 1.5
    estimate_timeout_s: 0.5
    lockstep_timeout_s: 10.0
