# detector_node.  fragment_aspect: a box narrower than this times its height, beside another
# box or cut by the panorama edge, is a piece of a robot and dropped before measuring (its
# field angle would put the robot 5-20 m away, and a robot peeking out behind a nearer one at
# least 20% too far; cbc_perception.detector.drop_fragments).  width_max_capture_gap_s: a box
# across (or ending at) the seam of two camera frames captured further apart than this (s,
# free-running cameras) takes its field angle from its height, since its width holds the
# robot's rotation between the two captures (cbc_perception.detector.HeightCue).
# field_angle_height_weight: every other box whose height the cameras see whole takes the mean
# of its width's and its height's field angles, the height weighted this much; -1 = the weight
# the model's calibration fitted (metadata height_weight, cbc detector calibrate), 0 = widths.
/**:
  ros__parameters:
    threads: 1
    score_threshold: -1.0
    fragment_aspect: 0.7
    width_max_capture_gap_s: 0.004
    field_angle_height_weight: -1.0
