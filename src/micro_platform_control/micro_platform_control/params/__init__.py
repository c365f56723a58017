"""Parameter tables of the nodes and what is generated from them (ROS-free; see :mod:`.schema`)."""
