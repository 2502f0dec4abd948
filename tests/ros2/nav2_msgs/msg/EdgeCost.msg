# Fields as in ros-navigation/navigation2 nav2_msgs (branch kilted, 71a1d84f49dc48e226c96619188ee12054824ff3); comments ours.
# One edge's cost for the DynamicEdgesScorer.
uint16 edgeid
float32 cost
