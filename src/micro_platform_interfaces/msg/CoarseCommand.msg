# Coarse actuator set-points: coordinator -> hardware_bridge / plant_simulator.
# header.stamp: time the set-point is for (the coarse trajectory's sample time).
std_msgs/Header header
# Positions of the vertical coarse actuators Y_C1..Y_C3 (m).
float64[3] position
# Velocity feedforward of Y_C1..Y_C3 (m/s).
float64[3] velocity
