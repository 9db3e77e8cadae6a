"""The MAVLink bridge: the only package that speaks MAVLink."""
