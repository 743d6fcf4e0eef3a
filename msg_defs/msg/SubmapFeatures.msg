# The network's features of one submap, cached in output bags so a prior map loads without the network.
std_msgs/Header header                 # stamp: the submap's centre-ping stamp; frame_id: odom frame
uint32 submap_id
string weights_sha256                  # the weights file that computed them (a prior map with other weights
                                       # is re-embedded)
sensor_msgs/PointCloud2 keypoints      # submap frame; fields x y z weight (float32), descriptor (float32, count W)
