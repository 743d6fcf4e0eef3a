"""Mission simulator: seabed terrain, survey path, INS/DVL dead reckoning, EM 2040-like MBES, presets.

Entry points: :func:`bathy_lc_ros.sim.mission.simulate_mission`, :func:`~bathy_lc_ros.sim.mission.write_mission_bag`,
:func:`~bathy_lc_ros.sim.mission.georeferenced_cloud`; presets in :mod:`bathy_lc_ros.sim.presets`.
"""
