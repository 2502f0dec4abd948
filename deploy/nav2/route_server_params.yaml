# Route Server parameters that make knowmesh's estimate the route cost.
# Merge into the robot's Nav2 params file (nav2_route's route_server node).
#
# knowmesh nav2 pushes every edge's estimated travel time, in seconds, to the
# DynamicEdgesScorer instance named KnowmeshTime (knowmesh nav2 --scorer).
# The route server sums all scorers: with DistanceScorer's weight at 0 the
# route cost is knowmesh's estimate alone; a small weight (say 0.05) adds
# 0.05 per metre as a tie-breaker. Keep CostmapScorer (or another scorer
# that only closes edges) if you use one for blockages.
route_server:
  ros__parameters:
    # The same file knowmesh nav2 gets with --graph.
    graph_filepath: "/etc/knowmesh/route_graph.geojson"
    edge_cost_functions: ["DistanceScorer", "KnowmeshTime"]
    DistanceScorer:
      plugin: "nav2_route::DistanceScorer"
      weight: 0.0
    KnowmeshTime:
      plugin: "nav2_route::DynamicEdgesScorer"
