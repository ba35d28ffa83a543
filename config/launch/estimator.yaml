# PLKF settings of the robots' estimator_node.  sigma_p2, sigma_v2, sigma_omega2 are the
# paper's defaults.  sigma_mu2 is not: the paper's 1e-6 rad^2 (0.06 deg) belongs to its
# 320x2112 panorama; the cpu-profile detector (96x544 panorama, 0.7 deg per pixel) measured
# a bearing error of 0.9 +- 0.9 deg (rms about 1.3 deg) on rendered robots 0.5-3 m away, so
# 4e-4 rad^2 here.  With 1e-6 the association gate rejects the right detection most frames
# and every frame starts new tracks.  gate_probability 0.9999: see cbc_estimation.tracks (at
# 0.99 one true detection in a hundred starts a duplicate track).  merge_distance_m is not set:
# it follows diameter_m (two tracks closer than one robot diameter follow one robot).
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
