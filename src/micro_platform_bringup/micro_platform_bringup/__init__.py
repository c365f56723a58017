"""Bring-up of the micro positioning platform's node graph: launcher, launch files, parameter
files, hw_run."""
