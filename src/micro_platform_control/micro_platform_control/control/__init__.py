"""Controller synthesis (PID, mixed-sensitivity H2/H-infinity), the discrete runtime controller and
closed-loop simulation."""
