# A cylindrical bathymetric submap built from MBES pings and dead reckoning.
std_msgs/Header header                 # stamp: centre-ping stamp; frame_id: odom frame
uint32 id
geometry_msgs/Pose pose                # T_odom_submap = DR pose of base_link at the centre ping
builtin_interfaces/Time first_ping_stamp
builtin_interfaces/Time last_ping_stamp
sensor_msgs/PointCloud2 cloud          # points in the submap frame, fields x y z float32
float64 travelled_m                    # DR distance travelled at the centre ping (m); drives the candidate search radius
