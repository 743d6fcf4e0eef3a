"""ROS 2 adapters (the only part of the package that imports rclpy).

- :mod:`.submap_builder`, :mod:`.detector`, :mod:`.backend`: one node class each, ``main()`` = console script.
- :mod:`.common`: parameters (from the typed config), QoS, validation and the node cores (ROS-free logic).
- :mod:`.diagnostics`: counters and /diagnostics; :mod:`.replay`: bag replay; :mod:`.live`: all nodes in one
  process.
"""
