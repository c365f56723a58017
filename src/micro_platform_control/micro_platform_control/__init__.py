"""ROS-free model, kinematics, synthesis, discrete control, simulation, metrics and bag analysis
for the dual-stage 3-DOF micro parallel positioning platform, plus the fine_controller, kinematics
and recorder nodes and the micro-platform command line."""
