/**:
  ros__parameters:
    threads: 1
    threshold: 0.3
