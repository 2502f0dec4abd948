# Fields as in ros-navigation/navigation2 nav2_msgs (branch kilted, 71a1d84f49dc48e226c96619188ee12054824ff3); comments ours.
uint16 nodeid
geometry_msgs/Point position
