"""Lab data: every log reader (CSV, ROS bags, Motive, Vicon, the runtime's log) and the model
identification from open-loop runs."""
