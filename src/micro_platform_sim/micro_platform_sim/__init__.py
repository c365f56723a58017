"""Plant simulator node (drop-in for the hardware bridge) and step experiment node for the micro
positioning platform."""
