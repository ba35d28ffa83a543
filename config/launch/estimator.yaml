# PLKF settings of the robots' estimator_node.  sigma_p2, sigma_v2, sigma_omega2 are the
# paper's defaults.  sigma_mu2 is not: the paper's 1e-6 rad^2 (0.06 deg) belongs to its
# 320x2112 panorama; the cpu-profile detector (96x544 panorama, 0.7 deg per pixel) measured
# a bearing error of 0.9 +- 0.9 deg (rms about 1.3 deg) on rendered robots 0.5-3 m away, so
# 4e-4 rad^2 here.  With 1e-6 the association gate rejects the right detection most frames
# and every frame starts new tracks.  gate_probability 0.9999: see cbc_estimation.tracks (at
# 0.99 one true detection in a hundred starts a duplicate track).  merge_distance_m is not set:
# it follows diameter_m (two tracks closer than one robot diameter follow one robot).
# motion_model plkf is the paper's single PLKF per track; imm tracks each neighbour with an
# IMM of PLKFs (cbc_estimation.imm; modes imm_sigma_p2 / imm_sigma_v2, imm_switch_rate_hz),
# which `cbc bench plkf` finds more consistent.  In this chain (3 perception episodes x 20 s,
# K-nearest on the committed policy, 2 shared cores) it gave AE 0.044 against 0.043, the same
# TE 0.04 m and AMD 0.88 m, at 13 ms per frame against 5.5 ms: no gain here, so plkf stays.
# With imm, set sigma_yaw2 (odometry yaw-rate error, rad^2/s; 0.18 for this simulator's
# heading disturbance when a frame may be handled before its odometry): see cbc_estimation.imm.
/**:
  ros__parameters:
    sigma_p2: 0.05
    sigma_v2: 0.1
    sigma_mu2: 4.0e-4
    sigma_omega2: 1.0e-4
    diameter_m: 0.3
    track_timeout_s: 1.0
    gate_probability: 0.9999
    min_hits: 3
    motion_model: plkf
