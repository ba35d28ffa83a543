# Values every CBC node shares (the /** wildcard matches every node in every namespace).
/**:
  ros__parameters:
    use_sim_time: true
