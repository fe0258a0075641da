"""Planning: arenas and map_server maps, the route planner, and plan-and-evaluate
(``srhc-pde plan``)."""
