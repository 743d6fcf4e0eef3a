"""ROS 2 adapters (the only part of the package that imports rclpy).

- :mod:`.submap_builder`, :mod:`.detector`, :mod:`.backend`: one node class each, ``main()`` = console script.
- :mod:`.builder_core`, :mod:`.detector_core`, :mod:`.backend_core`: each node's logic on core types and
  typestore messages (ROS-free, testable without spinning), with :mod:`.travel` (travelled distance),
  :mod:`.sequencing` (submaps in id order) and :mod:`.tf_static`; the rclpy classes only decode, lock, call a
  core and publish.
- :mod:`.validation`: decoded messages → core types or :class:`~.validation.BadMessage` (counted per reason).
- :mod:`.params`: node parameters from the typed config plus ``ros.*``; :mod:`.params_docs`: their table in
  docs/ros.md. :mod:`.qos`: QoS profiles. :mod:`.runtime`: worker thread and node process lifecycle.
- :mod:`.diagnostics`: counters and /diagnostics; :mod:`.replay`: bag replay; :mod:`.live`: all nodes in one
  process.
"""
