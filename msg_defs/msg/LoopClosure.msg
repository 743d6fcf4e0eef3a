# A relative-pose constraint between two submaps found by the loop-closure detector.
std_msgs/Header header                 # stamp: source centre-ping stamp; frame_id: odom frame
uint32 source_id                       # the newer submap
uint32 target_id                       # the earlier submap it closes onto
builtin_interfaces/Time source_stamp   # centre-ping stamp of the source submap
builtin_interfaces/Time target_stamp   # centre-ping stamp of the target submap
geometry_msgs/PoseWithCovariance relative_pose  # T_target_source after fine registration;
                                       # covariance 6x6 row-major (x y z rotX rotY rotZ) of a RIGHT
                                       # perturbation in the SOURCE submap frame: T_true = T * exp(d), d in
                                       # source-frame axes (not the header frame); directions the seabed
                                       # does not constrain carry a huge variance (m^2, rad^2)
uint32 num_matches
float32 consistency_rms_before         # metres, with DR poses
float32 consistency_rms_after          # metres, after registration
string target_map                      # "" (bags before 0.2.0: absent): the target is a submap of this mission;
                                       # otherwise the prior map (`--prior-map` output bag, by name) that
                                       # target_id / target_stamp belong to: the target's frame is its
                                       # corrected pose in that map
float64[] distortion                   # [] (bags before 0.3.0: absent): not measured; else [shear rad, stretch]: the
                                       # along-track distortion DR put into both submaps, i.e. a measurement of
                                       # the DR course bias and DVL scale error (verification/refine.py)
float64[] distortion_covariance        # [] or the 2x2 covariance of distortion, row-major
