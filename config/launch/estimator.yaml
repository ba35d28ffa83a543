# PLKF defaults from the paper.
/**:
  ros__parameters:
    sigma_p2: 0.05
    sigma_v2: 0.1
    sigma_mu2: 1.0e-6
    sigma_omega2: 1.0e-4
    diameter_m: 0.3
    track_timeout_s: 1.0
    gate_probability: 0.99
