"""vsd as a ROS 2 node through rmw_zenoh's key and liveliness format (issue 18), in the bus
process: no ROS 2 installation, messages CDR-encoded by rosbags' typestore."""
