# Fine actuator voltage command: fine_controller (or the bridge's inner loop) -> hardware_bridge / plant_simulator.
# header.stamp: the stamp of the scales sample this command answers (its sample time, not the send time), so a
#               receiver pairs command and sample by stamp, never by count or arrival.
# header.frame_id: empty.
std_msgs/Header header
# Absolute piezo drive voltages V1..V3 (V); the bridge clamps to its limits (0..10 V) and counts what it clamped.
float64[3] volts
