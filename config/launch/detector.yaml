/**:
  ros__parameters:
    threads: 1
    score_threshold: -1.0
