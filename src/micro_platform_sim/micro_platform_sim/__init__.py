"""Plant simulator node (drop-in for the hardware bridge), step experiment node and a graph launcher for the micro positioning platform."""
