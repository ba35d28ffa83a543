# PLKF settings of the robots' estimator_node.  sigma_p2, sigma_v2, sigma_omega2 are the
# paper's defaults.  sigma_mu2 is not: the paper's 1e-6 rad^2 (0.06 deg) belongs to its
# 320x2112 panorama; the committed cpu-profile detector (96x544 panorama, 0.7 deg per pixel)
# has a bearing error of 2.4 mrad per axis on rendered robots within 3 m, correlated from frame
# to frame (`cbc bench plkf`, measurements table), so 2e-5 rad^2 here: its long-run variance
# (cbc_estimation.bench.frame_correlated_r).  The bench's paper-Q PLKF is consistent in position
# at 6e-6 (R fitted, NEES 2.9); 2e-5 was the level measured in the loop (3 perception episodes x
# 20 s, K-nearest: AE 0.0390, TE 0.03 m, AMD 0.88 m, against 0.0387, 0.03 m, 0.88 m at the
# previous 4e-4).  4e-4 fitted the detector before its bearing fixes of 2026-12-16 (20 mrad of
# bias).  With 1e-6 the association gate rejected the right detection most frames (old detector)
# and every frame started new tracks.  gate_probability 0.9999: see cbc_estimation.tracks (at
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
    sigma_mu2: 2.0e-5
    sigma_omega2: 1.0e-4
    diameter_m: 0.3
    track_timeout_s: 1.0
    gate_probability: 0.9999
    min_hits: 3
    motion_model: plkf
